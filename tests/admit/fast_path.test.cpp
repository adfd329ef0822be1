// The fast paths of the store pipeline against the slow reference paths they replace: the
// parallel read -> derive -> admit -> write pass against derive_episode + the nlohmann tree
// serialisation + admit_train (byte for byte, any thread count), the raw-pointer float repr
// against records' writer, and the direct derived-record parser against the tree parser.
#include <catch2/catch.hpp>

#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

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

records::synthetic::StoreSpec seeded_spec() {
  records::synthetic::StoreSpec s;
  s.episodes = 18;
  s.steps_per_episode = 90;
  s.seed = 2026;
  s.offsets = 5;
  s.image_side = 4;
  s.distinct_blobs_per_episode = 3;
  s.success_rate = 0.5;
  return s;
}

}  // namespace

TEST_CASE("The parallel pipeline writes the bytes of the reference path on a seeded synthetic store", "[admit][fast]") {
  const fs::path root = failbank::test::fresh_dir("admit-fast-store");
  const auto spec = seeded_spec();
  records::synthetic::write_store(root, spec);
  // Two refusals of different kinds: a reader refusal (no COMPLETE) and an unknown outcome.
  const auto dead = records::synthetic::episode_id_for(spec, 4);
  fs::remove(root / "episodes" / dead.substr(0, 2) / dead / "COMPLETE");
  const auto lost = records::synthetic::episode_id_for(spec, 9);
  {
    std::ofstream out(root / "results" / lost / "result.json", std::ios::trunc);
    out << R"({"episodes":[{"success":true}],"init_state_offset":1})";
  }
  const std::vector<std::string> folds{"0", "3"};
  AdmitConfig cfg;
  cfg.mode = AdmissionMode::s1;  // S2 triggered targets are anchored: the re-serialised branch runs
  const Expected want = reference_pass(root, folds, cfg);
  REQUIRE(want.refusals.size() == 2);
  REQUIRE(want.episodes == spec.episodes - 2);

  std::string manifest_1thread;
  for (unsigned threads : {1u, 2u, 3u}) {
    INFO("threads " << threads);
    const fs::path out = root.parent_path() / (root.filename().string() + "-out" + std::to_string(threads));
    const fs::path round = root.parent_path() / (root.filename().string() + "-round" + std::to_string(threads));
    DeriveOptions opt;
    opt.heldout_offsets = folds;
    opt.threads = threads;
    opt.fail_on_refusal = false;  // the two refusals are listed, as the reference path lists them
    const FusedAdmission fused{cfg, round};
    const PipelineSummary p = run_pipeline(root, opt, out, &fused);
    REQUIRE(p.derive.episodes == want.episodes);
    REQUIRE(p.derive.refusals == want.refusals);
    for (std::size_t f = 0; f < folds.size(); ++f) {
      const std::string& o = folds[f];
      const fs::path dir = fold_dir(out, o), rdir = fold_dir(round, o);
      REQUIRE(slurp(dir / "train.jsonl") == want.derived_train.at(o));
      REQUIRE(slurp(dir / "validation.jsonl") == want.derived_validation.at(o));
      REQUIRE(slurp(rdir / "validation.jsonl") == want.derived_validation.at(o));
      REQUIRE(slurp(rdir / "train.jsonl") == want.round_train.at(o));
      REQUIRE(slurp(rdir / "manifest.json") == slurp(dir / "manifest.json"));
      REQUIRE(p.admit[f].kept > 0);
      REQUIRE(p.admit[f].anchored > 0);  // the anchored (re-serialised) branch is exercised
    }
    const std::string m = slurp(fold_dir(out, "0") / "manifest.json");
    if (threads == 1) manifest_1thread = m;
    REQUIRE(m == manifest_1thread);
    // No temp file is left behind.
    for (const auto& e : fs::recursive_directory_iterator(out))
      REQUIRE(e.path().filename().string().find(".tmp-") == std::string::npos);
  }
}

TEST_CASE("Fast python float repr matches the reference writer", "[admit][fast]") {
  auto check = [](double d) {
    std::string want;
    records::detail::append_python_float(want, d);
    char buf[40];
    const char* end = failbank::admit::detail::write_python_float(buf, d);
    REQUIRE(std::string(buf, static_cast<std::size_t>(end - buf)) == want);
  };
  for (double d : {0.0, -0.0, 1.0, -1.0, 0.1, 1e16, 1e15, 123456789012345678.0, 9999999999999998.0, 1e-4, 1e-5,
                   0.00012345, 1.5e-7, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, 0.1087, 1.0 / 3.0,
                   100.0, 1e22, 12345.678, -0.0001})
    check(d);
  failbank::Rng rng(11);
  for (int i = 0; i < 20000; ++i) {
    // Random bit patterns cover every exponent; skip the non-finite ones.
    const std::uint64_t bits = rng();
    const double d = std::bit_cast<double>(bits);
    if (std::isfinite(d)) check(d);
    check(rng.uniform(-2.0, 2.0));
  }
}

TEST_CASE("Direct derived record parser matches the tree parser", "[admit][fast]") {
  const fs::path root = failbank::test::fresh_dir("admit-fast-parse");
  auto spec = seeded_spec();
  spec.episodes = 4;
  spec.steps_per_episode = 40;
  records::synthetic::write_store(root, spec);
  derive_store(root);
  std::vector<std::string> lines;
  for_each_line(fold_dir(root, "0") / "train.jsonl", [&](std::string_view l, std::size_t) { lines.emplace_back(l); });
  REQUIRE(lines.size() == 120);
  const failbank::ErrorSite site{"f.jsonl", "line 1", ""};
  auto tree = [&](const std::string& l) { return records::parse_derived_record(nlohmann::json::parse(l), site); };

  // Canonical lines, and the same records written as Python's default json.dumps would (other
  // key order, spaces) with a bank_round tag and integer-valued floats.
  for (const auto& l : lines) REQUIRE(parse_derived_record_line(l, site) == tree(l));
  {
    nlohmann::ordered_json j;
    const nlohmann::json src = nlohmann::json::parse(lines[7]);
    for (auto it = src.rbegin(); it != src.rend(); ++it) j[it.key()] = *it;
    j["bank_round"] = "r2";
    j["risk_threshold"] = 1;
    j["teacher"]["recovery"] = true;
    j["offset"] = 17;
    const std::string spaced = j.dump(2);
    const auto d = parse_derived_record_line(spaced, site);
    REQUIRE(d == tree(spaced));
    REQUIRE(d.bank_round == std::optional<std::string>("r2"));
    REQUIRE(d.offset == "17");
    REQUIRE(d.teacher.recovery == 1.0);
    // Parsing into a reused record (the merge's path) gives the same records, also across a
    // line with other key orders and a bank_round and back.
    records::DerivedRecord reused;
    for (const auto& l : lines) {
      parse_derived_record_into(l, site, reused);
      REQUIRE(reused == tree(l));
    }
    parse_derived_record_into(spaced, site, reused);
    REQUIRE(reused == d);
    parse_derived_record_into(lines[3], site, reused);
    REQUIRE(reused == tree(lines[3]));
    REQUIRE_FALSE(reused.bank_round.has_value());
  }
  // Corrupted lines: both parsers accept (with equal records) or both refuse with a format_error.
  failbank::Rng rng(5);
  std::size_t refused = 0, accepted = 0;
  for (int i = 0; i < 3000; ++i) {
    std::string l = lines[rng.uniform_index(lines.size())];
    const std::size_t at = rng.uniform_index(l.size());
    switch (rng.uniform_index(3)) {
      case 0: l[at] = static_cast<char>(rng.uniform_index(256)); break;
      case 1: l.erase(at, 1); break;
      default: l.resize(at); break;
    }
    std::optional<records::DerivedRecord> a, b;
    try {
      a = parse_derived_record_line(l, site);
    } catch (const failbank::format_error& e) {
      REQUIRE_THAT(e.what(), Catch::Contains("f.jsonl") && Catch::Contains("line 1"));
    }
    try {
      const nlohmann::json j = nlohmann::json::parse(l);
      b = records::parse_derived_record(j, site);
    } catch (const nlohmann::json::exception&) {
    } catch (const failbank::format_error&) {
    }
    INFO(l);
    REQUIRE(a.has_value() == b.has_value());
    if (a) {
      REQUIRE(*a == *b);
      ++accepted;
    } else {
      ++refused;
    }
  }
  REQUIRE(refused > 1000);
  REQUIRE(accepted > 100);
  // A missing field and a wrong type name the field.
  std::string no_quiet = lines[0];
  no_quiet.replace(no_quiet.find("\"quiet\""), 7, "\"quieu\"");
  REQUIRE_THROWS_WITH(parse_derived_record_line(no_quiet, site), Catch::Contains("quiet") && Catch::Contains("missing"));
  std::string bad_k = lines[0];
  bad_k.replace(bad_k.find("\"k\":8"), 5, "\"k\":\"8\"");
  REQUIRE_THROWS_WITH(parse_derived_record_line(bad_k, site), Catch::Contains("aftermath.k"));
}
