// admit's parallel chunks and its lazy scan against the serial pass and the full parsers: the
// same bytes and counts for any thread count and chunk size, the same refusal (file, line,
// field) for a malformed line in the middle of a chunk, the scan accepting exactly the lines the
// full canonical parser accepts with the same fields, and the block-wise json.dumps copy equal to
// the byte-wise one.
#include <catch2/catch.hpp>

#include <bit>
#include <cstdint>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "failbank/admit/admit_scan.hpp"
#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/line_chunks.hpp"
#include "failbank/records/python_dumps.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"

namespace fa = failbank::admit;
namespace frec = failbank::records;
namespace cfs = std::filesystem;

namespace {

frec::synthetic::StoreSpec chunks_spec() {
  frec::synthetic::StoreSpec s;
  s.episodes = 8;
  s.steps_per_episode = 50;
  s.seed = 13;
  s.offsets = 3;
  s.image_side = 4;
  s.distinct_blobs_per_episode = 2;
  s.success_rate = 0.5;
  return s;
}

/// A derived root (release spelling when `release`) of the chunks_spec store, made once per tag.
cfs::path chunks_derived(const std::string& tag, bool release) {
  const cfs::path root = failbank::test::fresh_dir("admit-chunks-store-" + tag);
  frec::synthetic::write_store(root, chunks_spec());
  fa::DeriveOptions opt;
  if (release) opt.thresholds = fa::release_thresholds();
  const cfs::path derived = failbank::test::fresh_dir("admit-chunks-derived-" + tag);
  fa::derive_store(root, opt, derived);
  return derived;
}

fa::AdmitConfig chunks_cfg(bool release, unsigned threads, std::size_t chunk_bytes) {
  fa::AdmitConfig c;
  if (release) c.thresholds = fa::release_thresholds();
  c.thresholds.release_json_types = release;
  c.threads = threads;
  c.chunk_bytes = chunk_bytes;
  return c;
}

std::string chunks_error(const cfs::path& src, const fa::AdmitConfig& cfg, const std::string& tag) {
  try {
    fa::admit_store(src, failbank::test::fresh_dir("admit-chunks-err-" + tag), "offset_0", cfg);
  } catch (const failbank::error& e) {
    return e.what();
  }
  return "(no error)";
}

}  // namespace

TEST_CASE("line_chunk_start cuts at line starts and visit_lines numbers as for_each_line", "[admit][chunks]") {
  const std::string text = "a\n\nbcd\nef\ng";  // a blank line, a last line without '\n'
  for (std::size_t chunk = 1; chunk <= text.size() + 1; ++chunk) {
    INFO("chunk bytes " << chunk);
    std::vector<std::pair<std::string, std::size_t>> seen;
    std::size_t first = 1;
    const std::size_t n = fa::line_chunk_count(text.size(), chunk);
    for (std::size_t i = 0; i < n; ++i) {
      const std::size_t b = fa::line_chunk_start(text, chunk, i), e = fa::line_chunk_start(text, chunk, i + 1);
      REQUIRE(b <= e);
      REQUIRE((b == 0 || text[b - 1] == '\n'));
      first += fa::visit_lines(std::string_view(text).substr(b, e - b), first,
                               [&](std::string_view l, std::size_t k) { seen.emplace_back(std::string(l), k); });
    }
    REQUIRE(fa::line_chunk_start(text, chunk, n) == text.size());
    const std::vector<std::pair<std::string, std::size_t>> want{{"a", 1}, {"bcd", 3}, {"ef", 4}, {"g", 5}};
    REQUIRE(seen == want);
  }
}

TEST_CASE("admit in parallel chunks writes the serial pass's bytes and counts", "[admit][chunks]") {
  for (const bool release : {false, true}) {
    INFO("release " << release);
    const cfs::path derived = chunks_derived(release ? "rel" : "paper", release);
    const cfs::path serial_dst = failbank::test::fresh_dir("admit-chunks-serial");
    const auto serial = fa::admit_store(derived, serial_dst, "offset_0", chunks_cfg(release, 1, std::size_t{1} << 30));
    REQUIRE(serial.stats.kept > 0);
    REQUIRE(serial.stats.kept < serial.stats.input);
    REQUIRE(serial.validation_records > 0);
    const auto want = failbank::test::tree_digest(serial_dst / "derived");
    // Chunks of 1 KB (most empty), about one line, a few lines; 2 and 3 workers.
    for (const std::size_t chunk : {std::size_t{1000}, std::size_t{3000}, std::size_t{20000}})
      for (const unsigned threads : {2u, 3u}) {
        INFO("chunk " << chunk << " threads " << threads);
        const cfs::path dst = failbank::test::fresh_dir("admit-chunks-par");
        const auto par = fa::admit_store(derived, dst, "offset_0", chunks_cfg(release, threads, chunk));
        REQUIRE(failbank::test::tree_digest(dst / "derived") == want);
        REQUIRE(par.stats.input == serial.stats.input);
        REQUIRE(par.stats.kept == serial.stats.kept);
        REQUIRE(par.stats.dropped_stage == serial.stats.dropped_stage);
        REQUIRE(par.stats.dropped_failure == serial.stats.dropped_failure);
        REQUIRE(par.stats.anchored == serial.stats.anchored);
        REQUIRE(par.stats.real_deltas == serial.stats.real_deltas);
        REQUIRE(par.stats.eta_buckets == serial.stats.eta_buckets);
        REQUIRE(par.validation_records == serial.validation_records);
        REQUIRE(par.train_counts.records == serial.train_counts.records);
        REQUIRE(par.train_counts.by_stage == serial.train_counts.by_stage);
        REQUIRE(par.train_counts.corrected_targets == serial.train_counts.corrected_targets);
        REQUIRE(par.train_counts.from_failed_episodes == serial.train_counts.from_failed_episodes);
        REQUIRE(std::bit_cast<std::uint64_t>(par.train_counts.triggered_weight_mass) ==
                std::bit_cast<std::uint64_t>(serial.train_counts.triggered_weight_mass));
        REQUIRE(std::bit_cast<std::uint64_t>(par.train_counts.weight_mass) ==
                std::bit_cast<std::uint64_t>(serial.train_counts.weight_mass));
      }
  }
}

TEST_CASE("the scanned path and the full parser's path give the same round", "[admit][chunks]") {
  // A space after every top-level ':' of the input makes every line non-canonical, so each goes
  // through the general parser; the round (paper spelling, written from the parsed record) and
  // its counts must be those of the scanned path.
  const cfs::path derived = chunks_derived("general", false);
  const cfs::path scanned_dst = failbank::test::fresh_dir("admit-chunks-scanned");
  const auto scanned = fa::admit_store(derived, scanned_dst, "offset_0", chunks_cfg(false, 2, 20000));
  const cfs::path train = derived / "derived" / "folds" / "offset_0" / "train.jsonl";
  auto lines = failbank::test::read_lines(train);
  for (auto& l : lines) l.insert(l.find(':') + 1, " ");
  failbank::test::write_lines(train, lines);
  const cfs::path general_dst = failbank::test::fresh_dir("admit-chunks-general");
  const auto general = fa::admit_store(derived, general_dst, "offset_0", chunks_cfg(false, 2, 20000));
  REQUIRE(failbank::test::tree_digest(general_dst / "derived") == failbank::test::tree_digest(scanned_dst / "derived"));
  REQUIRE(general.stats.kept == scanned.stats.kept);
  REQUIRE(general.train_counts.corrected_targets == scanned.train_counts.corrected_targets);
  REQUIRE(std::bit_cast<std::uint64_t>(general.train_counts.weight_mass) ==
          std::bit_cast<std::uint64_t>(scanned.train_counts.weight_mass));
}

TEST_CASE("a malformed line in the middle of a chunk is refused with its file, line and field", "[admit][chunks]") {
  for (const bool release : {false, true}) {
    INFO("release " << release);
    const cfs::path derived = chunks_derived(release ? "bad-rel" : "bad-paper", release);
    const cfs::path fold = derived / "derived" / "folds" / "offset_0";
    auto train = failbank::test::read_lines(fold / "train.jsonl");
    REQUIRE(train.size() > 120);
    // Line 37 loses its curriculum_stage (a key the scan would read); line 90 is cut short.
    const std::string key = "\"curriculum_stage\":";
    const std::string line37 = train[36];
    const auto at = train[36].find(key);
    REQUIRE(at != std::string::npos);
    train[36].replace(at, key.size(), "\"curriculum_stag\":");
    train[89].resize(train[89].size() / 2);
    failbank::test::write_lines(fold / "train.jsonl", train);
    const std::string serial = chunks_error(derived, chunks_cfg(release, 1, std::size_t{1} << 30), "s");
    // ~4 KB lines in 20 KB chunks: line 37 sits inside a chunk, numbered from 1 by its worker.
    const std::string par = chunks_error(derived, chunks_cfg(release, 2, 20000), "p");
    CHECK_THAT(par, Catch::Contains((fold / "train.jsonl").string()) && Catch::Contains("line 37") &&
                        Catch::Contains("curriculum_stage") && Catch::Contains("missing"));
    REQUIRE(par == serial);

    // Fixed, the cut line 90 is the first failure, also named.
    train[36] = line37;
    failbank::test::write_lines(fold / "train.jsonl", train);
    const std::string cut = chunks_error(derived, chunks_cfg(release, 2, 9000), "c");
    CHECK_THAT(cut, Catch::Contains((fold / "train.jsonl").string()) && Catch::Contains("line 90"));
    REQUIRE(cut == chunks_error(derived, chunks_cfg(release, 1, std::size_t{1} << 30), "c1"));

    if (release) {
      // Release spelling re-writes validation.jsonl in chunks too: a bad line there is named.
      auto val = failbank::test::read_lines(fold / "validation.jsonl");
      REQUIRE(val.size() > 12);
      val[11] = "{\"record_id\": tru}";
      failbank::test::write_lines(fold / "validation.jsonl", val);
      const std::string v = chunks_error(derived, chunks_cfg(true, 2, 9000), "v");
      CHECK_THAT(v, Catch::Contains((fold / "validation.jsonl").string()) && Catch::Contains("line 12"));
      REQUIRE(v == chunks_error(derived, chunks_cfg(true, 1, std::size_t{1} << 30), "v1"));
    }
  }
}

TEST_CASE("the admit scan accepts exactly the canonical lines and reads their fields", "[admit][chunks]") {
  const cfs::path derived = chunks_derived("scan", true);
  const auto lines = failbank::test::read_lines(derived / "derived" / "folds" / "offset_0" / "train.jsonl");
  REQUIRE(lines.size() > 100);
  std::mt19937_64 rng(7);
  const std::string alphabet = "0123456789eE.-+\",:{}[] x\\\x7f";
  std::size_t accepted = 0, declined = 0;
  fa::CanonicalAdmitReader scanner;
  fa::CanonicalDerivedReader reader;
  frec::DerivedRecord d;
  fa::ScannedDerived s;
  for (std::size_t li = 0; li < lines.size(); ++li) {
    for (int variant = 0; variant < 8; ++variant) {
      std::string line = lines[li];
      if (variant > 0) {  // one byte changed, or a long / huge number spliced in
        const std::size_t pos = rng() % line.size();
        if (variant == 7) {
          const auto colon = line.find(":0.", pos);
          if (colon != std::string::npos) line.replace(colon + 1, 2, (li % 2) ? "1e999" : "0.000000000000000000000000000001");
        } else {
          line[pos] = alphabet[rng() % alphabet.size()];
        }
      }
      INFO("line " << li << " variant " << variant << ": " << line);
      const bool full = reader.read(line, d);
      const bool fast = scanner.scan(line, s);
      REQUIRE(fast == full);
      if (!full) {
        ++declined;
        continue;
      }
      ++accepted;
      REQUIRE(scanner.python_spelled() == reader.python_spelled());
      scanner.values(s);
      REQUIRE(scanner.python_spelled() == reader.python_spelled());  // (values() memoised, same verdict)
      REQUIRE(s.record_id == d.record_id);
      REQUIRE(s.episode_id == d.episode_id);
      REQUIRE(s.curriculum_stage == d.curriculum_stage);
      REQUIRE(s.bucket == d.teacher.bucket);
      REQUIRE(s.bank_round.has_value() == d.bank_round.has_value());
      REQUIRE(s.eventual_success == d.eventual_success);
      REQUIRE(s.formal_triggered == d.formal_projection.triggered);
      REQUIRE(s.triggered == d.triggered);
      REQUIRE(s.quiet == d.quiet);
      REQUIRE(s.nominal_action == d.nominal_action);
      REQUIRE(s.teacher_target == d.teacher_target);
      REQUIRE(std::bit_cast<std::uint64_t>(s.weight) == std::bit_cast<std::uint64_t>(d.teacher.weight));
      std::vector<std::string> want, got;
      if (d.nominal_action_chunk_ref)
        want.push_back("|" + d.nominal_action_chunk_ref->sha256 + d.nominal_action_chunk_ref->path +
                       std::to_string(d.nominal_action_chunk_ref->nbytes));
      for (const auto& [k, r] : d.observation_refs) want.push_back("o" + k + "|" + r.sha256 + r.path + std::to_string(r.nbytes));
      for (const auto& [k, r] : d.raw_observation_refs) want.push_back("r" + k + "|" + r.sha256 + r.path + std::to_string(r.nbytes));
      for (const auto& b : s.blobs)
        got.push_back(std::string(b.chunk ? "" : b.in_raw_map ? "r" : "o") + std::string(b.key) + "|" + std::string(b.sha256) +
                      std::string(b.path) + std::to_string(b.nbytes));
      REQUIRE(got == want);
    }
  }
  REQUIRE(accepted > lines.size());
  REQUIRE(declined > lines.size());
}

TEST_CASE("json.dumps by copying: the 64-byte blocks give the byte-wise copy's bytes", "[admit][chunks]") {
  const cfs::path derived = chunks_derived("dumps", true);
  const auto lines = failbank::test::read_lines(derived / "derived" / "folds" / "offset_0" / "validation.jsonl");
  REQUIRE(!lines.empty());
  std::mt19937_64 rng(3);
  std::size_t copied = 0, stopped = 0;
  for (std::size_t li = 0; li < lines.size(); ++li) {
    for (int variant = 0; variant < 6; ++variant) {
      std::string line = lines[li];
      // Inside a string: a space (kept), DEL or a non-ASCII byte (json.dumps escapes: stop);
      // outside: whitespace (dropped). At random places, so on every side of a block edge.
      const auto status = line.find("\"nominal_safe\"");
      if (variant == 1 && status != std::string::npos) line[status + 8] = ' ';
      if (variant == 2 && status != std::string::npos) line[status + 8] = '\x7f';
      if (variant == 3 && status != std::string::npos) line.replace(status + 8, 1, "\xc3\xa9");
      if (variant >= 4) {
        for (int k = 0; k < 3; ++k) {
          std::size_t pos = line.find(',', rng() % line.size());
          if (pos == std::string::npos) continue;
          // only a ',' outside strings: the next byte opens a key or a value
          if (line[pos + 1] == '"' || line[pos + 1] == '-' || (line[pos + 1] >= '0' && line[pos + 1] <= '9'))
            line.insert(pos + 1, variant == 4 ? " " : "\t ");
        }
      }
      INFO("line " << li << " variant " << variant);
      std::string fast, slow;
      const bool ok = frec::append_python_dumps_plain(fast, line);
      frec::append_python_dumps(slow, line);
      if (ok) {
        ++copied;
        REQUIRE(fast == slow);
      } else {
        ++stopped;
        REQUIRE((variant == 2 || variant == 3));
      }
    }
  }
  REQUIRE(copied > 0);
  REQUIRE(stopped > 0);
}
