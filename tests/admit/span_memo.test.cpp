// The memos of issue 13's speed work, against the paths without them: the step-view parser's
// per-episode memo of blob-reference members (records/step_view.hpp StepSpanMemo), the admit
// scan's member memo with its json.dumps bytes (admit/admit_scan.hpp BlobSpanMemo,
// admit_store.hpp AdmitChunk::plain_line), the float-repr verdicts memoised by token text
// (LazyNumberTokens::FloatTextVerdicts), the digit-mask number scan, and the disk blocks
// reserved ahead of the fold writers (records/file_io.hpp WriteAhead). Each memo must give
// exactly the result of a fresh parse of the same line, also when a line differs from a
// memoised one in a single byte.
#include <catch2/catch.hpp>

#include <sys/stat.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/admit/admit_scan.hpp"
#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/block_file.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/derived_io.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/records/python_dumps.hpp"
#include "failbank/records/step_view.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"
#include "reference_pass.hpp"

namespace smfa = failbank::admit;
namespace smrec = failbank::records;
namespace smfs = std::filesystem;

namespace {

/// A derived fold (release spelling) of a small synthetic store whose steps cycle through
/// `sets` blob sets, so blob-reference members repeat byte for byte.
std::vector<std::string> span_memo_derived_lines(const std::string& tag, std::size_t sets) {
  smrec::synthetic::StoreSpec spec;
  spec.episodes = 4;
  spec.steps_per_episode = 40;
  spec.seed = 91;
  spec.offsets = 2;
  spec.image_side = 4;
  spec.distinct_blobs_per_episode = sets;
  const smfs::path root = failbank::test::fresh_dir("span-memo-store-" + tag);
  smrec::synthetic::write_store(root, spec);
  smfa::DeriveOptions opt;
  opt.thresholds = smfa::release_thresholds();
  const smfs::path derived = failbank::test::fresh_dir("span-memo-derived-" + tag);
  smfa::derive_store(root, opt, derived);
  return failbank::test::read_lines(derived / "derived" / "folds" / "offset_0" / "train.jsonl");
}

/// Raw step lines of one synthetic episode whose steps cycle through `sets` blob sets.
std::vector<std::string> span_memo_raw_lines(std::size_t n, std::size_t sets, std::uint64_t seed, smrec::EpisodeRaw& hdr) {
  const auto dir = failbank::test::fresh_dir("span-memo-raw");
  smrec::synthetic::StoreSpec spec;
  spec.seed = seed;
  spec.distinct_blobs_per_episode = sets;
  smrec::BlobStore blobs(dir / "blobs", smrec::BlobStoreOptions{false});
  failbank::Rng rng(seed);
  const auto pool = smrec::synthetic::make_blob_pool(blobs, spec, rng);
  hdr = smrec::synthetic::make_episode_header(spec, 0);
  std::vector<std::string> out;
  for (std::size_t row = 0; row < n; ++row) {
    const double d = 0.3 - 0.25 * static_cast<double>(row) / static_cast<double>(n);
    const smrec::RawStep s = smrec::synthetic::make_step(hdr, pool, row, d, rng.uniform01() < 0.4, rng.uniform(-1, 1),
                                                        rng.uniform(-1, 1), 0.0, rng);
    out.push_back(smrec::raw_step_json(s));
  }
  smfs::remove_all(dir);
  return out;
}

/// The blob references of a scan, as one comparable string each.
std::vector<std::string> span_memo_blobs(const smfa::ScannedDerived& s) {
  std::vector<std::string> out;
  for (const auto& b : s.blobs)
    out.push_back(std::string(b.chunk ? "c" : b.in_raw_map ? "r" : "o") + std::string(b.key) + "|" + std::string(b.sha256) +
                  "|" + std::string(b.path) + "|" + std::to_string(b.nbytes));
  return out;
}

/// Single-byte and token edits inside the blob-reference members of a derived line.
std::string span_memo_edit(std::string line, int kind, std::mt19937_64& rng) {
  const auto obs = line.find("\"observation_refs\":");
  const auto raw = line.find("\"raw_observation_refs\":");
  REQUIRE(obs != std::string::npos);
  REQUIRE(raw != std::string::npos);
  switch (kind) {
    case 0: {  // a byte of a path (the digest then no longer matches it)
      const auto p = line.find("\"path\":\"", raw);
      line[p + 12] = line[p + 12] == 'a' ? 'b' : 'a';
      break;
    }
    case 1: {  // nbytes "-0" (valid JSON; json.dumps spells it "0")
      const auto p = line.find("\"nbytes\":", obs) + 9;
      const auto e = line.find(',', p);
      line.replace(p, e - p, "-0");
      break;
    }
    case 2: {  // one more shape dimension
      const auto p = line.find("\"shape\":[", raw) + 9;
      line.insert(p, "1,");
      break;
    }
    case 3: {  // DEL inside a dtype string (the scan keeps it; json.dumps escapes it)
      const auto p = line.find("\"dtype\":\"", obs) + 9;
      line.insert(p, "\x7f");
      break;
    }
    case 4: {  // keys out of order: the first two observation keys swapped
      const auto a = line.find("\"observation/image\"", obs);
      if (a != std::string::npos) line[a + 13] = 'z';
      break;
    }
    default: {  // a random byte anywhere in the members
      const std::size_t from = line.find("\"nominal_action_chunk_ref\":");
      const std::size_t pos = from + rng() % (line.size() - from);
      line[pos] = "0123456789\",:{}[]-ae\x7f"[rng() % 21];
    }
  }
  return line;
}

}  // namespace

TEST_CASE("The admit scan's member memo reads what a fresh scan reads, byte edits included", "[admit][memo]") {
  const auto lines = span_memo_derived_lines("scan", 3);
  REQUIRE(lines.size() > 60);
  std::mt19937_64 rng(5);
  smfa::CanonicalAdmitReader kept;  // one reader for every line: its memo fills and hits
  smfa::ScannedDerived a, b;
  std::size_t hits = 0, edited_accepted = 0, edited_declined = 0, plain_stops = 0;
  std::vector<std::string> all;  // the lines stay alive (a memo entry owns its bytes anyway)
  // Each kind of edit over all lines in turn, next to the original: with 3 blob sets an edited
  // member recurs every third line, so the memo holds it and hits (an edit that the memo took
  // for the original, or a hit that lost a flag of the member, would read differently).
  for (int kind = 0; kind < 8; ++kind)
    for (std::size_t i = 0; i < lines.size(); ++i) {
      all.push_back(lines[i]);
      all.push_back(span_memo_edit(lines[i], kind, rng));
    }
  for (std::size_t i = 0; i < all.size(); ++i) {
    const std::string& line = all[i];
    INFO("line " << i << ": " << line);
    smfa::CanonicalAdmitReader fresh;
    const bool got = kept.scan(line, a);
    const bool want = fresh.scan(line, b);
    REQUIRE(got == want);
    if (i % 2 != 0) (got ? edited_accepted : edited_declined) += 1;
    if (!got) continue;
    for (std::size_t k = 0; k < a.span_count; ++k)
      if (a.spans[k].memo && a.spans[k].memo->dumps_state != 0) ++hits;  // an entry used before
    REQUIRE(span_memo_blobs(a) == span_memo_blobs(b));
    REQUIRE(a.record_id == b.record_id);
    REQUIRE(a.curriculum_stage == b.curriculum_stage);
    REQUIRE(kept.python_spelled() == fresh.python_spelled());
    // json.dumps by copying: the member bytes from the memo equal the whole line's copy.
    smfa::detail::AdmitChunk split, whole;
    const bool split_ok = split.plain_line(line, a);
    const bool whole_ok = whole.plain_line(line);
    REQUIRE(split_ok == whole_ok);
    if (!whole_ok) ++plain_stops;
    REQUIRE(split.out.view() == whole.out.view());
    if (whole_ok && kept.python_spelled()) {  // (admit copies only lines whose numbers json.dumps keeps)
      std::string slow;
      smrec::append_python_dumps(slow, line);
      REQUIRE(split.out.view() == slow + "\n");
    }
  }
  CHECK(hits > lines.size());          // the memo was used
  CHECK(edited_accepted > 0);          // edits the grammar accepts (nbytes -0, a shape, a path byte)
  CHECK(edited_declined > 0);          // and edits it refuses
  CHECK(plain_stops > 0);              // DEL: json.dumps re-escapes, the copy stops in both ways
}

TEST_CASE("Float repr verdicts memoised by text tell prefixes and spellings apart", "[admit][memo]") {
  // One reader scans a line, then the same line with one float re-spelled (non-shortest,
  // longer, shorter), alternately: each verdict is the fresh reader's.
  const auto lines = span_memo_derived_lines("verdicts", 2);
  REQUIRE(!lines.empty());
  smfa::CanonicalAdmitReader kept;
  smfa::ScannedDerived s;
  std::size_t spelled = 0, not_spelled = 0;
  for (std::size_t i = 0; i < 40 && i < lines.size(); ++i) {
    const std::string& base = lines[i];
    const auto at = base.find("\"score\":") + 8;
    const auto end = base.find_first_of(",}", at);
    const std::string text = base.substr(at, end - at);
    for (const std::string& repl : {text, text + "0", text + "1", text.substr(0, text.size() - 1), std::string("0.850"),
                                    std::string("0.85"), std::string("8.5e-01"), std::string("-0.0")}) {
      const std::string line = base.substr(0, at) + repl + base.substr(end);
      INFO("score " << repl);
      smfa::CanonicalAdmitReader fresh;
      const bool ok = kept.scan(line, s);
      REQUIRE(ok == fresh.scan(line, s));
      if (!ok) continue;
      const bool v = kept.python_spelled();
      REQUIRE(v == fresh.python_spelled());
      (v ? spelled : not_spelled) += 1;
    }
  }
  CHECK(spelled > 0);
  CHECK(not_spelled > 0);
  // The table itself: texts that share a prefix are different entries.
  using Verdicts = smfa::detail::LazyNumberTokens::FloatTextVerdicts;
  auto v = std::make_unique<Verdicts>();
  const std::string buf = "0.55555555555555555555555555555555";
  auto& e3 = v->entry(buf.data(), 3);
  e3.known = true;
  e3.spelled = true;
  auto& e4 = v->entry(buf.data(), 4);
  CHECK_FALSE(e4.known);  // "0.55" is not "0.5"
  e4.known = true;
  e4.spelled = false;
  // Whichever slots the two texts hold, each reads back only its own verdict (or none).
  const auto& r3 = v->entry(buf.data(), 3);
  CHECK((!r3.known || r3.spelled));
  const auto& r4 = v->entry(buf.data(), 4);
  CHECK((!r4.known || !r4.spelled));
}

TEST_CASE("The digit-mask number scan accepts and declines what the full parser does", "[admit][memo]") {
  const auto lines = span_memo_derived_lines("numbers", 2);
  REQUIRE(!lines.empty());
  smfa::CanonicalAdmitReader scanner;
  smfa::CanonicalDerivedReader reader;
  smrec::DerivedRecord d;
  smfa::ScannedDerived s;
  const std::vector<std::string> tokens{"0",    "-0",  "01",   "0.5",  "-0.5", "00.5", "0.",   ".5",   "1.e5",
                                        "1e5",  "1E5", "1e+5", "1.5e-7", "-",   "--1",  "0.0",  "10",   "12345678901234567890123",
                                        "0.1234567890123456789012", "0.12345678901234567890123", "123456789012345678901234.5",
                                        "1234567890123456789012345678901.5", "0.000000000000000000000000000000000001",
                                        "1e999", "0.85", "0.850", "1.0", "-1.0"};
  std::size_t accepted = 0, declined = 0;
  for (std::size_t i = 0; i < 6 && i < lines.size(); ++i) {
    for (const char* key : {"\"score\":", "\"progress_delta\":", "\"risk_threshold\":"}) {
      const auto at = lines[i].find(key) + std::string_view(key).size();
      const auto end = lines[i].find_first_of(",}", at);
      for (const auto& t : tokens) {
        const std::string line = lines[i].substr(0, at) + t + lines[i].substr(end);
        INFO(key << " " << t);
        const bool full = reader.read(line, d);
        REQUIRE(scanner.scan(line, s) == full);
        std::size_t len = 0;
        const std::string text = line + "\n" + lines[i];  // the scan of a line inside a chunk
        REQUIRE(scanner.scan_line(text, s, len) == full);
        if (!full) {
          ++declined;
          continue;
        }
        ++accepted;
        REQUIRE(len == line.size());
        REQUIRE(scanner.python_spelled() == reader.python_spelled());
      }
    }
  }
  CHECK(accepted > 0);
  CHECK(declined > 0);
}

TEST_CASE("Step views through an episode's member memo equal the views without it", "[admit][memo]") {
  smrec::EpisodeRaw hdr;
  const auto base = span_memo_raw_lines(60, 3, 17, hdr);
  failbank::Rng rng(1717);
  std::vector<std::string> lines;  // alive while the memo holds views into them
  for (const auto& l : base) {
    lines.push_back(l);
    for (int k = 0; k < 4; ++k) {
      std::string e = l;
      const auto from = e.find("\"model_input_refs\":");
      const auto pos = static_cast<std::size_t>(from + rng.uniform_index(e.size() - from));
      e[pos] = static_cast<char>(e[pos] ^ static_cast<char>(1 + rng.uniform_index(127)));
      lines.push_back(e);
    }
  }
  smrec::StepSpanMemo memo;
  memo.clear();
  std::size_t viewed = 0, hits = 0;
  for (const auto& line : lines) {
    INFO("line: " << line);
    smrec::StepView with, without;
    const bool a = smrec::parse_step_view(line, with, memo);
    const bool b = smrec::parse_step_view(line, without);
    REQUIRE(a == b);
    if (!a) continue;
    ++viewed;
    for (auto* e : memo.hit)
      if (e && e->blobs_verified) ++hits;
    for (auto* e : memo.hit)
      if (e) e->blobs_verified = true;  // as the reader marks them
    REQUIRE(with.text.model_input_refs == without.text.model_input_refs);
    REQUIRE(with.text.raw_observation_refs == without.text.raw_observation_refs);
    REQUIRE(with.text.nominal_action_chunk_ref == without.text.nominal_action_chunk_ref);
    REQUIRE(with.text.executed_action == without.text.executed_action);
    REQUIRE(with.teacher_target == without.teacher_target);
    REQUIRE(with.episode_id == without.episode_id);
    REQUIRE(with.step_index == without.step_index);
  }
  CHECK(viewed > base.size());
  CHECK(hits > base.size());
}

TEST_CASE("A blob damaged behind a repeated member is still refused by derive", "[admit][memo]") {
  // Every step repeats one of two member byte strings; the blob of the second set is damaged,
  // so the first step that references it (row 1) refuses the episode, memo or not.
  smrec::synthetic::StoreSpec spec;
  spec.episodes = 2;
  spec.steps_per_episode = 12;
  spec.seed = 33;
  spec.distinct_blobs_per_episode = 2;
  const smfs::path root = failbank::test::fresh_dir("span-memo-damaged");
  smrec::synthetic::write_store(root, spec);
  smrec::StoreReader reader(root);
  const auto dirs = reader.episode_dirs();
  REQUIRE(!dirs.empty());
  smrec::ViewScratch vs;
  REQUIRE_FALSE(reader.load_view(dirs.front(), vs).has_value());
  const smrec::StepView& second = vs.episode.steps.at(1);
  const std::string span(second.text.raw_observation_refs);
  const auto p = span.find("\"path\":\"") + 8;
  const std::string path = span.substr(p, span.find('"', p) - p);
  {
    std::fstream f(root / "blobs" / path, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(-1, std::ios::end);
    f.put('\x01');
  }
  smrec::StoreReader again(root);
  const auto refusal = again.load_view(dirs.front(), vs);
  REQUIRE(refusal.has_value());
  CHECK_THAT(refusal->message(), Catch::Contains("row 1") && Catch::Contains("raw_observation_refs"));
}

TEST_CASE("Fold writers with blocks reserved ahead write exactly their bytes and keep no spare blocks", "[admit][memo]") {
  const smfs::path dir = failbank::test::fresh_dir("span-memo-write-ahead");
  std::string block(300000, 'x');
  for (std::size_t i = 0; i < block.size(); i += 97) block[i] = '\n';
  std::string want;
  {
    smfa::BlockFile f(dir / "blocks.jsonl");
    for (int k = 0; k < 12; ++k) {
      block[5] = static_cast<char>('a' + k);
      f.write_at(f.reserve(block.size()), block);
      want += block;
    }
    f.commit();
  }
  {
    smfa::AtomicLineWriter w(dir / "lines.jsonl");
    for (int k = 0; k < 12; ++k) {
      block[5] = static_cast<char>('a' + k);
      w.lines_block(block, 1);
      w.line("small");
    }
    w.commit();
  }
  std::string want_lines;
  for (int k = 0; k < 12; ++k) {
    block[5] = static_cast<char>('a' + k);
    want_lines += block + "small\n";
  }
  for (const auto& [name, bytes] : {std::pair{std::string("blocks.jsonl"), want}, std::pair{std::string("lines.jsonl"), want_lines}}) {
    INFO(name);
    REQUIRE(failbank::test::slurp(dir / name) == bytes);
    struct stat st {};
    REQUIRE(::stat((dir / name).c_str(), &st) == 0);
    CHECK(static_cast<std::size_t>(st.st_size) == bytes.size());
    // At most the file's own blocks (plus file-system slack), not the reserved steps ahead of it.
    CHECK(static_cast<std::uint64_t>(st.st_blocks) * 512 < bytes.size() + (std::uint64_t{1} << 20));
  }
}
