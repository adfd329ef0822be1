// What admit does to the lines it writes, against the slower ways it replaced (issue 13, session
// 11): the anchored target written into a copied line equals the token-by-token re-spelling;
// json.dumps by copying with its 64-byte blocks run to a part's end (readable_end) equals the copy
// without; the float-spelling verdicts taken in prefetched batches equal one token at a time; and
// the blob claims shared by admit's workers give each blob one check, hand a failed verdict to the
// chunks that deferred to it, and leave the refusal the serial pass's.
#include <catch2/catch.hpp>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "failbank/admit/admit_scan.hpp"
#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/records/python_dumps.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"

namespace wlfa = failbank::admit;
namespace wlrec = failbank::records;
namespace wlfs = std::filesystem;

namespace {

wlrec::synthetic::StoreSpec written_lines_spec() {
  wlrec::synthetic::StoreSpec s;
  s.episodes = 8;
  s.steps_per_episode = 60;
  s.seed = 29;
  s.offsets = 3;
  s.image_side = 4;
  s.distinct_blobs_per_episode = 2;
  s.success_rate = 0.5;
  return s;
}

/// A store and its derived root in the release spelling, made once per tag.
struct WrittenLinesStore {
  wlfs::path store, derived;
};
WrittenLinesStore written_lines_store(const std::string& tag) {
  WrittenLinesStore out;
  out.store = failbank::test::fresh_dir("admit-written-store-" + tag);
  wlrec::synthetic::write_store(out.store, written_lines_spec());
  wlfa::DeriveOptions opt;
  opt.thresholds = wlfa::release_thresholds();
  out.derived = failbank::test::fresh_dir("admit-written-derived-" + tag);
  wlfa::derive_store(out.store, opt, out.derived);
  return out;
}

wlfa::AdmitConfig written_lines_cfg(wlfa::AdmissionMode mode, unsigned threads, std::size_t chunk_bytes) {
  wlfa::AdmitConfig c;
  c.mode = mode;
  c.thresholds = wlfa::release_thresholds();
  c.thresholds.release_json_types = true;
  c.threads = threads;
  c.chunk_bytes = chunk_bytes;
  return c;
}

/// Offsets just past every structural ',' and ':' of a canonical line (outside strings), and 0.
std::vector<std::size_t> written_lines_cuts(const std::string& line) {
  std::vector<std::size_t> cuts{0};
  bool in_string = false;
  for (std::size_t i = 0; i < line.size(); ++i) {
    if (line[i] == '"') in_string = !in_string;
    else if (!in_string && (line[i] == ',' || line[i] == ':')) cuts.push_back(i + 1);
  }
  return cuts;
}

std::string written_lines_error(const wlfs::path& src, const wlfa::AdmitConfig& cfg, const std::string& tag) {
  try {
    wlfa::admit_store(src, failbank::test::fresh_dir("admit-written-err-" + tag), "offset_0", cfg);
  } catch (const failbank::error& e) {
    return e.what();
  }
  return "(no error)";
}

}  // namespace

TEST_CASE("an anchored target written into the copied line equals the token-by-token re-spelling", "[admit][written]") {
  // A space after each line's first ':' makes every train line non-canonical: the general path
  // writes an anchored record through append_python_dumps with the target set, the scanned path
  // (the same store without the spaces) copies the line around the new target. In mode s1 every
  // triggered S2_mid record is anchored too.
  const auto st = written_lines_store("anchored");
  const wlfs::path train = st.derived / "derived" / "folds" / "offset_0" / "train.jsonl";
  for (const auto mode : {wlfa::AdmissionMode::s1, wlfa::AdmissionMode::s1s2}) {
    INFO("mode " << wlfa::mode_name(mode));
    const wlfs::path scanned_dst = failbank::test::fresh_dir("admit-written-anchored-scanned");
    const auto scanned = wlfa::admit_store(st.derived, scanned_dst, "offset_0", written_lines_cfg(mode, 2, 30000));
    REQUIRE(scanned.stats.anchored > 0);
    const auto original = failbank::test::read_lines(train);
    auto spaced = original;
    for (auto& l : spaced) l.insert(l.find(':') + 1, " ");
    failbank::test::write_lines(train, spaced);
    const wlfs::path general_dst = failbank::test::fresh_dir("admit-written-anchored-general");
    const auto general = wlfa::admit_store(st.derived, general_dst, "offset_0", written_lines_cfg(mode, 2, 30000));
    failbank::test::write_lines(train, original);
    REQUIRE(general.stats.anchored == scanned.stats.anchored);
    REQUIRE(failbank::test::tree_digest(general_dst / "derived") == failbank::test::tree_digest(scanned_dst / "derived"));
  }
}

TEST_CASE("json.dumps by copying with a readable end past the part gives the bytes of the copy without",
          "[admit][written]") {
  const auto st = written_lines_store("dumps");
  const auto lines = failbank::test::read_lines(st.derived / "derived" / "folds" / "offset_0" / "validation.jsonl");
  REQUIRE(!lines.empty());
  std::mt19937_64 rng(11);
  std::size_t parts = 0, stopped = 0;
  for (std::size_t li = 0; li < lines.size() && li < 60; ++li) {
    for (int variant = 0; variant < 4; ++variant) {
      std::string line = lines[li];
      // Strings holding ',' and ':' (not separators), one holding DEL (json.dumps escapes it:
      // both copies stop), and whitespace outside strings (dropped, the blocks leave).
      const auto status = line.find("\"nominal_safe\"");
      if (variant == 1 && status != std::string::npos) line.replace(status + 1, 7, "a,b:c,d");
      if (variant == 2 && status != std::string::npos) line[status + 5] = '\x7f';
      if (variant == 3) line.insert(line.find(',', line.size() / 2) + 1, " ");
      // The line inside a larger buffer whose bytes after it may be read: the next line.
      const std::string buffer = line + '\n' + lines[(li + 1) % lines.size()];
      const auto cuts = written_lines_cuts(line);
      for (int k = 0; k < 40; ++k) {
        std::size_t a = cuts[rng() % cuts.size()], b = cuts[rng() % cuts.size()];
        if (k == 0) a = 0, b = line.size();
        if (k == 1) b = line.size();
        if (a > b) std::swap(a, b);
        const std::string_view part(buffer.data() + a, b - a);
        INFO("line " << li << " variant " << variant << " part [" << a << ", " << b << ")");
        const std::size_t room = part.size() * 3 / 2 + 48;
        std::string with(room + 64, '#'), without(part.size() * 3 / 2 + 16, '#');
        const std::size_t n_with = wlrec::python_dumps_plain(with.data(), part, buffer.data() + buffer.size());
        const std::size_t n_without = wlrec::python_dumps_plain(without.data(), part);
        REQUIRE(n_with == n_without);
        REQUIRE(with.compare(room, 64, std::string(64, '#')) == 0);  // no write past the room
        if (n_with == static_cast<std::size_t>(-1)) {
          ++stopped;
          continue;
        }
        ++parts;
        REQUIRE(with.substr(0, n_with) == without.substr(0, n_without));
      }
    }
  }
  CHECK(parts > 1000);
  CHECK(stopped > 0);
}

TEST_CASE("float-spelling verdicts in prefetched batches: a re-spelled token anywhere is found", "[admit][written]") {
  // A token list longer than a batch (64), as LazyNumberTokens holds it, every float its own
  // repr; then each token in turn re-spelled (a trailing zero: the same value, not its repr).
  std::vector<std::string> texts;
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0.001, 9.0);
  for (int i = 0; i < 150; ++i) {
    std::string t;
    wlrec::detail::append_python_float(t, i % 3 == 0 ? 0.5 : u(rng));  // repeats, as a line has
    texts.push_back(t);
  }
  for (std::size_t bad = 0; bad <= texts.size(); ++bad) {
    std::string buf;
    std::vector<std::pair<std::size_t, std::size_t>> at;
    for (std::size_t i = 0; i < texts.size(); ++i) {
      const std::string t = i == bad ? texts[i] + "0" : texts[i];
      at.emplace_back(buf.size(), t.size());
      buf += t;
      buf += ',';
    }
    buf += std::string(32, ' ');  // readable bytes after the last token, as in a chunk
    wlfa::detail::LazyNumberTokens tokens;
    tokens.clear(buf.data() + buf.size());
    for (const auto& [off, n] : at) tokens.tokens.push_back({buf.data() + off, static_cast<std::uint32_t>(n), true, false, 0.0});
    INFO("re-spelled token " << bad);
    REQUIRE(tokens.python_spelled() == (bad == texts.size()));
    REQUIRE(tokens.python_spelled() == (bad == texts.size()));  // (the verdicts memoised, the same answer)
  }
}

TEST_CASE("blob claims: one check per blob, deferred verdicts settled, a failed one fails the chunk", "[admit][written]") {
  using Claim = wlfa::detail::SharedBlobsOk::Claim;
  wlfa::detail::SharedBlobsOk shared;
  const std::string a(64, 'a'), b(64, 'b');
  REQUIRE(shared.claim(a, true) == Claim::check);
  REQUIRE(shared.claim(a, true) == Claim::deferred);  // another worker meets it meanwhile
  // A serial re-run may not defer: it waits for the verdict, and claims the blob itself when
  // the verdict was not a pass.
  std::atomic<int> waiter{-1};
  std::thread t([&] { waiter = static_cast<int>(shared.claim(a, false)); });
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  CHECK(waiter == -1);  // still waiting on the claim
  shared.release(a, false);
  t.join();
  REQUIRE(waiter == static_cast<int>(Claim::check));
  shared.release(a, true);
  REQUIRE(shared.claim(a, true) == Claim::passed);
  REQUIRE(shared.claim(a, false) == Claim::passed);
  // Settling: a passed blob joins the worker's own set; a failed one throws.
  wlfa::detail::DigestSet own;
  std::vector<std::string> deferred{a};
  shared.settle(deferred, own);
  REQUIRE(deferred.empty());
  REQUIRE(own.count(a) == 1);
  REQUIRE(shared.claim(b, true) == Claim::check);
  std::thread r([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(30));
    shared.release(b, false);
  });
  deferred = {b};
  CHECK_THROWS_AS(shared.settle(deferred, own), wlfa::detail::DeferredBlobFailed);  // (after the wait)
  r.join();
  REQUIRE(own.count(b) == 0);
  REQUIRE_FALSE(shared.verdict(b));
}

TEST_CASE("a damaged blob shared by chunks read at once is refused as the serial pass refuses it", "[admit][written]") {
  // Small chunks: an episode's lines span many chunks, which the workers read at the same time,
  // so a blob is met by several workers while one of them checks it (deferred verdicts).
  const auto st = written_lines_store("blob");
  // Damage the chunk-ref blob of a record in the middle of the train fold (its episode's other
  // steps name it too).
  const auto lines = failbank::test::read_lines(st.derived / "derived" / "folds" / "offset_0" / "train.jsonl");
  REQUIRE(lines.size() > 100);
  const std::string& mid = lines[lines.size() / 2];
  const auto ref = mid.find("\"nominal_action_chunk_ref\":{");
  REQUIRE(ref != std::string::npos);
  const auto path_at = mid.find("\"path\":\"", ref) + 8;
  const wlfs::path victim = st.store / "blobs" / mid.substr(path_at, mid.find('"', path_at) - path_at);
  REQUIRE(wlfs::is_regular_file(victim));
  {
    std::fstream f(victim, std::ios::in | std::ios::out | std::ios::binary);
    f.seekg(-1, std::ios::end);
    char c = 0;
    f.read(&c, 1);
    f.seekp(-1, std::ios::end);
    c = static_cast<char>(c ^ 0x5a);
    f.write(&c, 1);
  }
  const std::string serial = written_lines_error(st.derived, written_lines_cfg(wlfa::AdmissionMode::s1s2, 1, 6000), "serial");
  REQUIRE(serial.find(victim.filename().string()) != std::string::npos);
  REQUIRE(serial.find("line ") != std::string::npos);
  for (unsigned threads : {2u, 3u, 4u})
    for (int rep = 0; rep < 3; ++rep) {
      INFO(threads << " threads, run " << rep);
      REQUIRE(written_lines_error(st.derived, written_lines_cfg(wlfa::AdmissionMode::s1s2, threads, 6000), "par") == serial);
    }
}
