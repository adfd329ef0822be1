// admit's chunk reader (admit/line_chunks.hpp LineChunkFile): pread into a buffer the caller
// reuses gives exactly the chunks line_chunk_start cuts from the whole text, for any chunk size,
// any order of chunks and one buffer shared by all of them (lines longer than a chunk and than
// the reader's read-ahead, blank lines, no final '\n', empty files); a file cut short while it is
// read is an io_error naming it; and the paper mode's validation.jsonl, now copied chunk by
// chunk, is the source's bytes with its lines counted as before.
#include <catch2/catch.hpp>

#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/line_chunks.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"

namespace fa = failbank::admit;
namespace frec = failbank::records;
namespace cfs = std::filesystem;

namespace {

void chunk_file_write(const cfs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::trunc | std::ios::binary);
  out << bytes;
}

std::string chunk_file_slurp(const cfs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

/// Lines of seeded lengths (some blank, some longer than the reader's 64 KiB read-ahead),
/// optionally without the final '\n'.
std::string chunk_file_text(std::uint32_t seed, std::size_t lines, bool final_newline) {
  std::mt19937 rng(seed);
  std::string t;
  for (std::size_t i = 0; i < lines; ++i) {
    const auto kind = static_cast<unsigned>(rng() % 10);
    const std::size_t len = kind == 0 ? 0 : kind == 1 ? 70000 + rng() % 70000 : kind < 5 ? rng() % 40 : 3000 + rng() % 3000;
    for (std::size_t k = 0; k < len; ++k) t += static_cast<char>('a' + (i + k) % 26);
    if (i + 1 < lines || final_newline) t += '\n';
  }
  return t;
}

}  // namespace

TEST_CASE("LineChunkFile reads the chunks line_chunk_start cuts, into one reused buffer", "[admit][chunks]") {
  const cfs::path dir = failbank::test::fresh_dir("admit-chunk-file");
  std::vector<std::string> texts{"", "\n", "\n\n\n", "a", "a\n", "a\n\nbcd\nef\ng", std::string(200000, 'x'),
                                 std::string(200000, 'x') + "\n" + std::string(5, 'y')};
  for (std::uint32_t seed = 1; seed <= 4; ++seed) {
    texts.push_back(chunk_file_text(seed, 60, seed % 2 == 0));
  }
  for (std::size_t t = 0; t < texts.size(); ++t) {
    const std::string& text = texts[t];
    const cfs::path p = dir / ("t" + std::to_string(t) + ".jsonl");
    chunk_file_write(p, text);
    const fa::LineChunkFile in(p);
    REQUIRE(in.size() == text.size());
    // One buffer for every chunk of every size and order: a long chunk read after short ones
    // grows it, a short one after a long one must not see the old bytes.
    frec::detail::ByteBuffer buf;
    for (const std::size_t chunk : {std::size_t{1}, std::size_t{2}, std::size_t{7}, std::size_t{1000}, std::size_t{4096},
                                    std::size_t{65536}, std::size_t{65537}, std::size_t{1} << 20}) {
      INFO("text " << t << " (" << text.size() << " bytes), chunk " << chunk);
      const std::size_t n = fa::line_chunk_count(text.size(), chunk);
      if (n > 20000) continue;  // one-byte chunks of the long texts: covered by the short ones
      std::string joined;
      for (std::size_t i = 0; i < n; ++i) {
        const std::size_t b = fa::line_chunk_start(text, chunk, i), e = fa::line_chunk_start(text, chunk, i + 1);
        const std::string_view got = in.chunk(chunk, i, buf);
        REQUIRE(got == std::string_view(text).substr(b, e - b));
        joined.append(got);
      }
      REQUIRE(joined == text);
      // Backwards, so each read follows a different one.
      for (std::size_t i = n; i-- > 0;) {
        const std::size_t b = fa::line_chunk_start(text, chunk, i), e = fa::line_chunk_start(text, chunk, i + 1);
        REQUIRE(in.chunk(chunk, i, buf) == std::string_view(text).substr(b, e - b));
      }
      // Past the last chunk: nothing.
      REQUIRE(in.chunk(chunk, n, buf).empty());
    }
  }
}

TEST_CASE("LineChunkFile refuses a file cut short while it is read, naming it", "[admit][chunks]") {
  const cfs::path dir = failbank::test::fresh_dir("admit-chunk-file-short");
  const cfs::path p = dir / "train.jsonl";
  chunk_file_write(p, chunk_file_text(9, 200, true));
  const fa::LineChunkFile in(p);
  const std::size_t size = in.size();
  REQUIRE(size > 100000);
  REQUIRE(::truncate(p.c_str(), static_cast<off_t>(size / 2)) == 0);
  frec::detail::ByteBuffer buf;
  const std::size_t chunk = 4096;
  REQUIRE_NOTHROW(in.chunk(chunk, 0, buf));  // still there
  try {
    for (std::size_t i = 0; i < fa::line_chunk_count(size, chunk); ++i) (void)in.chunk(chunk, i, buf);
    FAIL("no error for a file cut short");
  } catch (const failbank::io_error& e) {
    CHECK_THAT(e.what(), Catch::Contains(p.string()) && Catch::Contains("while being read"));
  }
}

TEST_CASE("paper-mode admit copies validation.jsonl byte for byte and counts its lines", "[admit][chunks]") {
  frec::synthetic::StoreSpec spec;
  spec.episodes = 6;
  spec.steps_per_episode = 40;
  spec.seed = 31;
  spec.offsets = 3;
  spec.image_side = 4;
  spec.distinct_blobs_per_episode = 2;
  const cfs::path store = failbank::test::fresh_dir("admit-chunk-file-store");
  frec::synthetic::write_store(store, spec);
  const cfs::path derived = failbank::test::fresh_dir("admit-chunk-file-derived");
  fa::derive_store(store, {}, derived);
  const cfs::path val = derived / "derived" / "folds" / "offset_0" / "validation.jsonl";
  const std::string original = chunk_file_slurp(val);
  std::size_t lines = 0;
  for (char c : original) lines += c == '\n';
  REQUIRE(lines > 10);
  // As written; with blank lines inside and no final '\n' (still copied exactly, still counted
  // as visit_lines counts: blank lines are no records, a last line without '\n' is one).
  const std::size_t mid = original.find('\n', original.size() / 2) + 1;
  const std::string edited = "\n" + original.substr(0, mid) + "\n\n" + original.substr(mid);
  const std::string unterminated = edited.substr(0, edited.size() - 1);
  for (const std::string* bytes : {&original, &edited, &unterminated}) {
    chunk_file_write(val, *bytes);
    for (const std::size_t chunk : {std::size_t{500}, std::size_t{5000}, std::size_t{1} << 20})
      for (const unsigned threads : {1u, 2u, 3u}) {
        INFO("chunk " << chunk << " threads " << threads << " bytes " << bytes->size());
        fa::AdmitConfig cfg;
        cfg.threads = threads;
        cfg.chunk_bytes = chunk;
        const cfs::path dst = failbank::test::fresh_dir("admit-chunk-file-round");
        const auto s = fa::admit_store(derived, dst, "offset_0", cfg);
        REQUIRE(chunk_file_slurp(dst / "derived" / "folds" / "offset_0" / "validation.jsonl") == *bytes);
        REQUIRE(s.validation_records == lines);
      }
  }
}

TEST_CASE("paper-mode admit copies a blob-reference member only when it is the writer's spelling",
          "[admit][chunks]") {
  // The paper spelling copies a kept line's blob-reference members from the line when their
  // bytes are what the writer would write (admit_store.hpp paper_member_spans). A DEL in a map
  // key (the writer escapes it as \u007f) or an integer "-0" in a shape (the writer writes 0)
  // must not be copied: the round equals the one the general parser's path writes from the
  // parsed records (every line made non-canonical by a space after its first ':').
  frec::synthetic::StoreSpec spec;
  spec.episodes = 6;
  spec.steps_per_episode = 40;
  spec.seed = 37;
  spec.offsets = 3;
  spec.image_side = 4;
  spec.distinct_blobs_per_episode = 2;
  spec.success_rate = 0.5;
  const cfs::path store = failbank::test::fresh_dir("admit-splice-store");
  frec::synthetic::write_store(store, spec);
  const cfs::path derived = failbank::test::fresh_dir("admit-splice-derived");
  fa::derive_store(store, {}, derived);
  const cfs::path train = derived / "derived" / "folds" / "offset_0" / "train.jsonl";
  std::vector<std::string> lines;
  {
    std::istringstream in(chunk_file_slurp(train));
    for (std::string l; std::getline(in, l);) lines.push_back(l);
  }
  REQUIRE(lines.size() > 60);
  std::size_t edited_del = 0, edited_zero = 0;
  for (std::size_t i = 0; i < lines.size(); ++i) {
    std::string& l = lines[i];
    if (i % 3 == 0) {  // a DEL inside the first observation_refs key (still sorted: 0x7f sorts last)
      const auto at = l.find("\"observation_refs\":{\"");
      REQUIRE(at != std::string::npos);
      const auto key_end = l.find('"', at + 21);
      l.insert(key_end, 1, '\x7f');
      ++edited_del;
    } else if (i % 3 == 1) {  // an integer -0 in the first shape of raw_observation_refs
      const auto at = l.find("\"raw_observation_refs\":{");
      const auto shape = l.find("\"shape\":[", at);
      REQUIRE(shape != std::string::npos);
      l.insert(shape + 9, "-0,");
      ++edited_zero;
    }
  }
  auto write = [&](const std::vector<std::string>& ls) {
    std::string bytes;
    for (const auto& l : ls) bytes += l + "\n";
    chunk_file_write(train, bytes);
  };
  write(lines);
  fa::AdmitConfig cfg;
  cfg.threads = 2;
  cfg.chunk_bytes = 20000;
  cfg.verify_sources = false;  // the shapes were edited, not the blobs
  const cfs::path scanned_dst = failbank::test::fresh_dir("admit-splice-scanned");
  const auto scanned = fa::admit_store(derived, scanned_dst, "offset_0", cfg);
  REQUIRE(scanned.stats.kept > 10);
  const std::string round = chunk_file_slurp(scanned_dst / "derived" / "folds" / "offset_0" / "train.jsonl");
  CHECK(round.find('\x7f') == std::string::npos);  // escaped, not copied
  CHECK(round.find("\\u007f") != std::string::npos);
  CHECK(round.find("[-0,") == std::string::npos);  // re-spelled, not copied
  for (auto& l : lines) l.insert(l.find(':') + 1, " ");
  write(lines);
  const cfs::path general_dst = failbank::test::fresh_dir("admit-splice-general");
  const auto general = fa::admit_store(derived, general_dst, "offset_0", cfg);
  REQUIRE(general.stats.kept == scanned.stats.kept);
  REQUIRE(chunk_file_slurp(general_dst / "derived" / "folds" / "offset_0" / "train.jsonl") == round);
  CHECK(edited_del > 10);
  CHECK(edited_zero > 10);
}
