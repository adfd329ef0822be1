// The step-view fast path of the store pipeline (records/step_view.hpp): a canonical raw line is
// read into a view and its copied members are spliced into the derived record verbatim; any line
// that is not provably canonical falls back to the full parse + re-serialisation. Both must give
// the bytes of the reference path (StoreReader::load_all + derive_episode + the nlohmann tree
// serialisation + admit_train), on adversarial content as well.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <string>
#include <string_view>
#include <vector>

#include "failbank/admit/derive_store.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"
#include "reference_pass.hpp"

using namespace failbank::admit;
namespace records = failbank::records;
namespace fs = std::filesystem;
using failbank::test::Expected;
using failbank::test::reference_pass;
using failbank::test::slurp;

namespace {

/// The derived and admitted lines of `steps` as one episode, through derive_episode_lines.
std::pair<std::string, std::string> derive_lines(const records::EpisodeRaw& hdr, const std::vector<records::StepView>& steps,
                                                 bool success) {
  static const FusedAdmission fused{[] {
                                      AdmitConfig c;
                                      c.mode = AdmissionMode::s1;  // anchored targets: the re-serialised branch
                                      return c;
                                    }(),
                                    {}};
  failbank::admit::detail::EpisodeBlocks blk;
  derive_episode_lines(hdr, steps, EpisodeOutcome{success, "1"}, Thresholds{}, &fused, true, blk);
  return {std::string(blk.lines()), std::string(blk.admitted())};
}

/// Seeded steps whose copied members hold every float form the writer produces: exponent forms,
/// integral values, -0.0 (written 0.0), subnormals, null barriers, empty blob maps and shapes.
std::vector<records::RawStep> seeded_steps(std::size_t n, std::uint64_t seed, records::EpisodeRaw& hdr) {
  const auto dir = failbank::test::fresh_dir("view-steps");
  records::synthetic::StoreSpec spec;
  spec.seed = seed;
  records::BlobStore blobs(dir / "blobs", records::BlobStoreOptions{false});
  failbank::Rng rng(seed);
  const auto pool = records::synthetic::make_blob_pool(blobs, spec, rng);
  hdr = records::synthetic::make_episode_header(spec, 0);
  std::vector<records::RawStep> out;
  const double specials[] = {1e-05, 1e+16, 0.0001, -0.0, 1e22, 5e-324, 1.0, -2.0, 123456789012345678.0, 0.1, 1.5e-7};
  for (std::size_t row = 0; row < n; ++row) {
    const double d = 0.3 - 0.25 * static_cast<double>(row) / static_cast<double>(n);
    records::RawStep s = records::synthetic::make_step(hdr, pool, row, d, rng.uniform01() < 0.4, rng.uniform(-1, 1),
                                                       rng.uniform(-1, 1), rng.uniform01() < 0.1 ? 1.0 : 0.0, rng);
    for (int k = 0; k < failbank::kActionDim; ++k) {
      if (rng.uniform01() < 0.3) s.teacher_target(k) = specials[rng.uniform_index(std::size(specials))];
      if (rng.uniform01() < 0.3) s.nominal_action(k) = specials[rng.uniform_index(std::size(specials))];
      if (rng.uniform01() < 0.2) s.teacher_target(k) = rng.uniform(-1, 1) * std::pow(10.0, rng.uniform(-30.0, 30.0));
    }
    if (rng.uniform01() < 0.3) s.formal_projection.translation(1) = specials[rng.uniform_index(std::size(specials))];
    if (rng.uniform01() < 0.3) s.formal_projection.min_barrier.reset();
    else if (rng.uniform01() < 0.3) s.formal_projection.min_barrier = specials[rng.uniform_index(std::size(specials))];
    if (rng.uniform01() < 0.1) s.raw_observation_refs.clear();
    if (rng.uniform01() < 0.1) s.nominal_action_chunk_ref->shape.clear();
    if (rng.uniform01() < 0.2) s.formal_projection.active_constraints = -3;
    out.push_back(std::move(s));
  }
  fs::remove_all(dir);
  return out;
}

/// Replace the first occurrence of `from` (which must exist) by `to`.
std::string replace_first(std::string line, std::string_view from, std::string_view to) {
  const auto at = line.find(from);
  REQUIRE(at != std::string::npos);
  return line.replace(at, from.size(), to);
}

/// The text of the first number after `prefix`.
std::pair<std::size_t, std::size_t> number_after(const std::string& line, const std::string& prefix) {
  const auto at = line.find(prefix);
  REQUIRE(at != std::string::npos);
  const std::size_t b = at + prefix.size();
  const std::size_t e = line.find_first_of(",]}", b);
  return {b, e - b};
}

/// Edits of a canonical line that keep it valid JSON a parser accepts but make (at least one of)
/// the copied members non-canonical, so the view must refuse and the full path must decide.
const std::vector<std::pair<const char*, std::function<std::string(const std::string&)>>>& span_edits() {
  static const std::vector<std::pair<const char*, std::function<std::string(const std::string&)>>> edits{
      {"non-shortest float in executed_action",
       [](const std::string& in) { std::string l = in;
         auto [b, n] = number_after(l, "\"executed_action\":[");
         const std::string num = l.substr(b, n);
         const std::size_t e = std::min(num.find('e'), num.size());  // "1.5" -> "1.50", "1e-05" -> "1.0e-05"
         return l.insert(b + e, num.substr(0, e).find('.') == std::string::npos ? ".0" : "0");
       }},
      {"-0.0 in nominal_action", [](const std::string& in) { std::string l = in;
         auto [b, n] = number_after(l, "\"nominal_action\":[");
         return l.replace(b, n, "-0.0");
       }},
      {"upper-case exponent in executed_action", [](const std::string& in) { std::string l = in;
         auto [b, n] = number_after(l, "\"executed_action\":[");
         return l.replace(b, n, "1E-05");
       }},
      {"unnormalised exponent in formal min_barrier", [](const std::string& in) { std::string l = in;
         auto [b, n] = number_after(l, "\"formal_projection\":{\"active_constraints\":");
         (void)n;
         auto [mb, mn] = number_after(l, "\"min_barrier\":");
         REQUIRE(mb > b);
         return l.replace(mb, mn, "2.5e-01");
       }},
      {"integer in a float field of the translation", [](const std::string& in) { std::string l = in;
         auto [b, n] = number_after(l, "\"translation\":[");
         return l.replace(b, n, "1");
       }},
      {"unicode escape in a blob map key",
       [](const std::string& in) { std::string l = in; return replace_first(l, "\"observation/image\"", "\"observation/im\\u0061ge\""); }},
      {"unicode escape in the formal status", [](const std::string& in) { std::string l = in;
         const auto at = l.find("\"triggered\":");
         REQUIRE(at != std::string::npos);
         const auto s = l.rfind("\"status\":\"", at);
         return l.insert(s + 10, "\\u0041");
       }},
      {"DEL in the formal status", [](const std::string& in) { std::string l = in;
         const auto at = l.find("\"triggered\":");
         const auto s = l.rfind("\"status\":\"", at);
         return l.insert(s + 10, "\x7f");
       }},
      {"-0 integer in a blob", [](const std::string& in) { std::string l = in;
         auto [b, n] = number_after(l, "\"nominal_action_chunk_ref\":{\"dtype\":\"<f4\",\"kind\":\"npy\",\"nbytes\":");
         return l.replace(b, n, "-0");
       }},
      {"whitespace after a colon", [](const std::string& in) { std::string l = in; return replace_first(l, "\"done\":", "\"done\": "); }},
      {"key order", [](const std::string& in) { std::string l = in;
         const std::string done = l.substr(1, l.find(',') - 1);  // "done":false
         l.erase(1, done.size() + 1);
         l.insert(l.size() - 1, "," + done);
         return l;
       }},
      {"raw UTF-8 in the task description", [](const std::string& in) { std::string l = in; return replace_first(l, "mango on", "mang\xc3\xb3 on"); }},
  };
  return edits;
}

}  // namespace

TEST_CASE("Step views of canonical lines equal the full parse and splice the writer's bytes", "[admit][view]") {
  records::EpisodeRaw hdr;
  const auto steps = seeded_steps(400, 7, hdr);
  std::vector<std::string> lines;
  std::vector<records::StepView> fast, full;
  lines.reserve(steps.size());
  for (const auto& s : steps) lines.push_back(records::raw_step_json(s));
  for (std::size_t i = 0; i < steps.size(); ++i) {
    INFO("line: " << lines[i]);
    records::StepView v;
    REQUIRE(records::parse_step_view(lines[i], v));  // every line our writer produces takes the fast path
    REQUIRE(v.full == nullptr);
    const records::StepView ref = records::view_of(steps[i]);
    CHECK(v.episode_id == ref.episode_id);
    CHECK(v.step_index == ref.step_index);
    CHECK(v.infer_call_index == ref.infer_call_index);
    CHECK(v.teacher_target == ref.teacher_target);
    CHECK(v.nominal_action == ref.nominal_action);
    CHECK(v.triggered == ref.triggered);
    CHECK(v.min_barrier == ref.min_barrier);
    CHECK(v.formal_status == ref.formal_status);
    CHECK(v.progress_delta == ref.progress_delta);
    CHECK(v.cost == ref.cost);
    CHECK(v.cost_pair_min_distance == ref.cost_pair_min_distance);
    CHECK(v.cost_pair_count == ref.cost_pair_count);
    CHECK(v.has_cost_pair_name == ref.has_cost_pair_name);
    CHECK(v.formal_correction_norm == ref.formal_correction_norm);
    fast.push_back(v);
    full.push_back(ref);
  }
  for (bool success : {true, false}) {
    const auto a = derive_lines(hdr, fast, success);
    const auto b = derive_lines(hdr, full, success);
    REQUIRE(a.first.size() > 0);
    REQUIRE(a.second.size() > 0);
    REQUIRE(a.first == b.first);
    REQUIRE(a.second == b.second);
  }
  // And the full path is the reference serialisation of derive_episode's records.
  std::string want;
  for (const auto& d : derive_episode(hdr, steps, EpisodeOutcome{true, "1"}))
    want += records::canonical_json(records::to_json_value(d)) + "\n";
  REQUIRE(derive_lines(hdr, fast, true).first == want);
}

TEST_CASE("Candidate members that repeat checked bytes are skipped only when the bytes are identical", "[admit][view]") {
  // The view parser skips a candidate's full_action / translation / min_barrier (and the
  // nominal action) with one memcmp when they repeat the executed action, the formal
  // translation or the formal min_barrier byte for byte. Lines built that way, and lines whose
  // candidate text only shares a prefix with those spans, must read exactly as the full parse.
  records::EpisodeRaw hdr;
  auto steps = seeded_steps(60, 13, hdr);
  auto after = [](const std::string& l, const std::string& key) {
    const auto c = l.find("\"projection_candidates\":[");
    REQUIRE(c != std::string::npos);
    const auto at = l.find(key, c);
    REQUIRE(at != std::string::npos);
    return at + key.size();
  };
  auto same_view = [&](const std::string& line) {
    INFO("line: " << line);
    records::StepView v;
    REQUIRE(records::parse_step_view(line, v));
    const records::RawStep s = records::parse_raw_step_line(line, {});
    const records::StepView ref = records::view_of(s);
    CHECK(v.teacher_target == ref.teacher_target);
    CHECK(v.nominal_action == ref.nominal_action);
    CHECK(v.min_barrier == ref.min_barrier);
    CHECK(v.formal_correction_norm == ref.formal_correction_norm);
    CHECK(v.step_index == ref.step_index);
    CHECK(derive_lines(hdr, {v}, true) == derive_lines(hdr, {ref}, true));
  };
  std::size_t candidates = 0;
  for (auto& s : steps) {
    s.nominal_action = s.teacher_target;
    for (auto& c : s.projection_candidates) {
      c.full_action = s.teacher_target;
      c.translation = s.formal_projection.translation;
      c.min_barrier = s.formal_projection.min_barrier;
      ++candidates;
    }
    const std::string line = records::raw_step_json(s);
    same_view(line);
    // A longer number / vector that starts with the repeated bytes: not a repeat, checked in full.
    // (One more mantissa digit: before the exponent, if any, so the number stays in range.)
    auto longer = [](std::string l, std::size_t end) {
      const auto b = l.find_last_of(",[:", end - 1) + 1;
      const auto e = l.find_first_of("eE", b);
      return l.insert(e < end ? e : end, "5");
    };
    std::string l = line;
    const auto mb = after(l, "\"min_barrier\":");
    if (l.compare(mb, 4, "null") != 0) same_view(longer(l, l.find_first_of(",}]", mb)));
    l = line;
    same_view(longer(l, l.find(']', after(l, "\"full_action\":["))));
    // Out of range where a repeat would have been: the view refuses, the full parser too.
    l = line;
    const auto tr = after(l, "\"translation\":[");
    l.replace(tr, l.find(',', tr) - tr, "1e999");
    records::StepView v;
    CHECK_FALSE(records::parse_step_view(l, v));
    CHECK_THROWS(records::parse_raw_step_line(l, {}));
  }
  REQUIRE(candidates > 0);
}

TEST_CASE("A non-canonical copied member makes the view fall back and the bytes stay those of the full path", "[admit][view]") {
  records::EpisodeRaw hdr;
  const auto steps = seeded_steps(60, 11, hdr);
  for (const auto& [name, edit] : span_edits()) {
    INFO("edit: " << name);
    for (std::size_t i = 0; i < steps.size(); i += 7) {
      const std::string line = edit(records::raw_step_json(steps[i]));
      INFO("line: " << line);
      records::StepView v;
      REQUIRE_FALSE(records::parse_step_view(line, v));
      // The full parse still accepts the line (the edits keep it valid), and the single-step
      // episode of its view derives to the bytes of the reference serialisation.
      const records::RawStep s = records::parse_raw_step_line(line, {});
      std::string want;
      for (const auto& d : derive_episode(hdr, std::vector<records::RawStep>{s}, EpisodeOutcome{true, "1"}))
        want += records::canonical_json(records::to_json_value(d)) + "\n";
      REQUIRE(derive_lines(hdr, {records::view_of(s)}, true).first == want);
    }
  }
}

TEST_CASE("The pipeline on a store with adversarial lines writes the bytes of the reference path", "[admit][view]") {
  const fs::path root = failbank::test::fresh_dir("admit-view-store");
  records::synthetic::StoreSpec spec;
  spec.seed = 99;
  spec.image_side = 4;
  spec.distinct_blobs_per_episode = 3;
  records::BlobStore blobs(root / "blobs", records::BlobStoreOptions{false});
  failbank::Rng rng(99);
  const auto& edits = span_edits();
  std::vector<std::size_t> fallbacks;  // per episode, the rows written with an edit
  std::vector<fs::path> dirs;
  for (std::size_t e = 0; e < 4; ++e) {
    const auto pool = records::synthetic::make_blob_pool(blobs, spec, rng);
    records::EpisodeRaw hdr = records::synthetic::make_episode_header(spec, e);
    hdr.result_ref.reset();
    records::EpisodeWriter w(root, hdr, records::EpisodeWriterOptions{false});
    std::size_t edited = 0;
    double progress = 0.3;
    for (std::size_t row = 0; row < 80; ++row) {
      const double d = 0.32 - 0.003 * static_cast<double>(row);  // crosses 0.1087 m near row 70
      const double pre = progress;
      progress -= rng.uniform(-0.001, 0.004);
      const records::RawStep s = records::synthetic::make_step(hdr, pool, row, d, d < 0.27 && rng.uniform01() < 0.5, pre,
                                                               progress, d < 0.06 ? 1.0 : 0.0, rng);
      std::string line = records::raw_step_json(s);
      const std::size_t k = (row + 3 * e) % (edits.size() + 3);
      if (k < edits.size()) {
        line = edits[k].second(line);
        ++edited;
      }
      w.append_line(line);
    }
    fallbacks.push_back(edited);
    const records::Json result{{"episodes", records::Json::array({records::Json{{"success", e % 2 == 0}}})},
                               {"init_state_offset", static_cast<std::int64_t>(e % 2)}};
    dirs.push_back(w.commit(result));
  }

  // The reader's views: exactly the edited rows fall back to a full parse. The "-0" nbytes edit
  // makes a blob reference's size wrong, which the blob check (on by default) refuses; this test
  // is about the parse, so it reads without it.
  records::ReaderOptions unverified;
  unverified.verify_blobs = false;
  {
    records::StoreReader reader(root, unverified);
    records::ViewScratch vs;
    for (std::size_t e = 0; e < dirs.size(); ++e) {
      REQUIRE_FALSE(reader.load_view(dirs[e], vs).has_value());
      REQUIRE(vs.episode.steps.size() == 80);
      REQUIRE(vs.episode.fallback.size() == fallbacks[e]);
      std::size_t full = 0;
      for (const auto& v : vs.episode.steps) full += v.full != nullptr;
      REQUIRE(full == fallbacks[e]);
    }
  }

  const std::vector<std::string> folds{"0", "1"};
  AdmitConfig cfg;
  cfg.mode = AdmissionMode::s1;
  const Expected want = reference_pass(root, folds, cfg, unverified);
  REQUIRE(want.refusals.empty());
  for (unsigned threads : {1u, 2u}) {
    INFO("threads " << threads);
    const fs::path out = root.parent_path() / (root.filename().string() + "-out" + std::to_string(threads));
    const fs::path round = root.parent_path() / (root.filename().string() + "-round" + std::to_string(threads));
    DeriveOptions opt;
    opt.heldout_offsets = folds;
    opt.threads = threads;
    opt.verify_blobs = false;
    const FusedAdmission fused{cfg, round};
    const PipelineSummary p = run_pipeline(root, opt, out, &fused);
    REQUIRE(p.derive.refusals.empty());
    REQUIRE(p.derive.records == 4 * 80);
    for (const auto& f : folds) {
      REQUIRE(slurp(fold_dir(out, f) / "train.jsonl") == want.derived_train.at(f));
      REQUIRE(slurp(fold_dir(out, f) / "validation.jsonl") == want.derived_validation.at(f));
      REQUIRE(slurp(fold_dir(round, f) / "train.jsonl") == want.round_train.at(f));
    }
  }
}

TEST_CASE("A corrupted line never yields a view the full parser would refuse or read differently", "[admit][view][fuzz]") {
  records::EpisodeRaw hdr;
  const auto steps = seeded_steps(40, 23, hdr);
  failbank::Rng rng(2323);
  std::size_t viewed = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    std::string line = records::raw_step_json(steps[rng.uniform_index(steps.size())]);
    const auto flips = 1 + rng.uniform_index(3);
    for (std::uint64_t f = 0; f < flips; ++f) {
      const auto pos = static_cast<std::size_t>(rng.uniform_index(line.size()));
      line[pos] = static_cast<char>(line[pos] ^ static_cast<char>(1 + rng.uniform_index(255)));
    }
    records::StepView v;
    if (!records::parse_step_view(line, v)) continue;
    INFO("line: " << line);
    records::RawStep s;
    REQUIRE_NOTHROW(s = records::parse_raw_step_line_general(line, {}));
    ++viewed;
    REQUIRE(derive_lines(hdr, {v}, true) == derive_lines(hdr, {records::view_of(s)}, true));
    REQUIRE(v.episode_id == s.episode_id);
  }
  CHECK(viewed > 0);  // flips inside digits or strings keep some lines canonical
}
