// Schema v1 both ways (issue 13). Stores shaped like the ones the authors' release writes
// (records/recorder.py, schema_v1.py, blobs.py at Mingyuee88/FailBank d29a9f1), written here by
// hand from its documented format, pass through our reader, derive, admit and merge; a store that
// is truly invalid is refused naming file and field; the release-compat outputs have the
// release's JSON types, manifest layout and json.dumps spelling.
#include <catch2/catch.hpp>

#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/admit/admit_store.hpp"
#include "failbank/core/rng.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/records/episode_store.hpp"
#include "failbank/records/npy.hpp"
#include "failbank/records/python_dumps.hpp"
#include "failbank/records/synthetic.hpp"
#include "../records/test_support.hpp"
#include "reference_pass.hpp"

using namespace failbank::admit;
namespace records = failbank::records;
namespace fs = std::filesystem;
using failbank::test::slurp;
using Json = nlohmann::json;

namespace {

void write_bytes(const fs::path& p, const std::string& bytes) {
  fs::create_directories(p.parent_path());
  std::ofstream f(p, std::ios::binary);
  f << bytes;
}

/// A store written the way the release's EpisodeRecorder writes one: canonical JSON with a
/// trailing newline for episode.json and COMPLETE, blobs as np.save bytes named by their sha256
/// with `nbytes` = the array's data bytes, a result file outside the episode (absolute or relative
/// path) or inline ("result.json", source "inline").
struct ReleaseStore {
  fs::path root;

  Json blob(const std::vector<double>& values) {
    const records::NpyArray a = records::make_npy<double>({static_cast<std::int64_t>(values.size())}, values);
    const std::string bytes = records::npy_encode(a);
    const std::string sha = records::sha256_hex(bytes);
    const std::string rel = sha.substr(0, 2) + "/" + sha + ".npy";
    write_bytes(root / "blobs" / rel, bytes);
    return Json{{"kind", "npy"}, {"sha256", sha}, {"path", rel}, {"dtype", "<f8"},
                {"shape", Json::array({values.size()})}, {"nbytes", values.size() * 8}};
  }

  struct Options {
    bool nulls = false;             ///< infer_call_index, nominal_action_chunk_ref, seed null
    bool cost_only = false;         ///< runtime_info {"cost": ...} on every third row
    bool no_barrier = false;        ///< formal_projection.min_barrier null on every row
    std::string result = "abs";     ///< abs | rel (relative to the cwd) | inline
    bool success = true;
    int offset = 0;
    int steps = 20;
  };

  /// Returns the episode directory.
  fs::path episode(const std::string& eid, const Options& o) {
    const Json chunk = blob({0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7});
    const Json img = blob({1.0, 2.0});
    std::string lines;
    double d = 0.2 - 0.005 * o.offset, progress = 0.2;
    for (int t = 0; t < o.steps; ++t) {
      const bool trig = t % 4 == 1;
      Json nom = Json::array({0.1, -0.2, 0.3, 0.0, 0.1, 0.2, 1.0});
      Json tgt = nom;
      if (trig) tgt[0] = 0.15;
      const Json barrier = o.no_barrier ? Json(nullptr) : Json(d - 0.09);
      const double pre = progress;
      progress -= 0.003;
      Json ri = (o.cost_only && t % 3 == 0)
                    ? Json{{"cost", 0.0}}
                    : Json{{"cost", 0.0}, {"cost_pair_min_distance", d}, {"cost_pair_min_name", "mango_1:box_1"},
                           {"cost_pair_contacts", 0}, {"cost_pair_count", 1}, {"shield_observe_only", true}};
      Json cands = Json::array(
          {Json{{"name", "nominal"}, {"translation", Json::array({0.1, -0.2, 0.3})}, {"full_action", nom},
                {"action_delta_norm", 0.0}, {"min_barrier", nullptr}, {"active_constraints", nullptr},
                {"status", "identity/no_qp"}, {"qp_executed", false}, {"reused_formal_result", false}, {"parameters", Json::object()}},
           Json{{"name", "late_margin"}, {"translation", Json::array({tgt[0], tgt[1], tgt[2]})}, {"full_action", tgt},
                {"action_delta_norm", trig ? 0.05 : 0.0}, {"min_barrier", barrier}, {"active_constraints", trig ? 1 : 0},
                {"status", trig ? "projected" : "nominal_safe"}, {"qp_executed", false}, {"reused_formal_result", true},
                {"parameters", Json{{"alpha", 3.0}}}}});
      Json s{{"schema_version", "se_hwm_learning_record/v1"},
             {"episode_id", eid},
             {"step_index", t + 10},
             {"infer_call_index", o.nulls ? Json(nullptr) : Json(t)},
             {"task_description", "pick the mango"},
             {"raw_observation_refs", Json{{"agentview_image", img}}},
             {"model_input_refs", Json{{"observation/image", img}}},
             {"nominal_action_chunk_ref", o.nulls ? Json(nullptr) : chunk},
             {"nominal_action", nom},
             {"executed_action", tgt},
             {"formal_projection", Json{{"translation", Json::array({tgt[0], tgt[1], tgt[2]})}, {"min_barrier", barrier},
                                        {"active_constraints", trig ? 1 : 0}, {"status", trig ? "projected" : "nominal_safe"},
                                        {"triggered", trig}}},
             {"projection_candidates", cands},
             {"progress_pre", pre},
             {"progress_post", progress},
             {"progress_delta", progress - pre},
             {"goal", Json{{"object", "mango_1"}, {"region_center", {0.1, 0.2}}, {"region_extent", {0.05, 0.05}}}},
             {"object_positions", Json{{"mango_1_pos", {0.1, 0.2, 0.3}}}},
             {"reward", 0.0},
             {"done", t + 1 == o.steps},
             {"runtime_info", ri},
             {"recorder_diagnostics", Json::object()}};
      lines += records::canonical_json(s) + "\n";
      d -= 0.004;
    }
    const fs::path dir = root / "episodes" / eid.substr(0, 2) / eid;
    fs::create_directories(dir);
    write_bytes(dir / "raw_steps.jsonl", lines);
    const Json result{{"init_state_offset", o.offset}, {"status", "pass"},
                      {"episodes", Json::array({Json{{"success", o.success}, {"policy_induced_cost", 0.0}}})}};
    Json result_ref;
    Json checksums = Json::object();
    if (o.result == "inline") {
      const std::string text = records::canonical_json(result) + "\n";
      write_bytes(dir / "result.json", text);
      result_ref = Json{{"path", "result.json"}, {"sha256", records::sha256_hex(text)}, {"source", "inline"}};
      checksums["result.json"] = Json{{"sha256", records::sha256_hex(text)}, {"size_bytes", text.size()}};
    } else {
      const fs::path rel = fs::path("results") / eid / "result.json";
      const std::string text = result.dump(2);
      write_bytes(root.parent_path() / rel, text);
      result_ref = Json{{"path", o.result == "rel" ? rel.string() : (root.parent_path() / rel).string()},
                        {"sha256", records::sha256_hex(text)},
                        {"source", "result.json"}};
    }
    const Json manifest{{"schema_version", "se_hwm_learning_record/v1"},
                        {"episode_id", eid},
                        {"task_description", "pick the mango"},
                        {"seed", o.nulls ? Json(nullptr) : Json(3)},
                        {"runtime_method", "formal_late_margin"},
                        {"config", Json{{"candidate_set", {"nominal", "late_margin"}}, {"oracle_radius", 0.04}}},
                        {"goal", Json{{"object", "mango_1"}, {"region_center", {0.1, 0.2}}, {"region_extent", {0.05, 0.05}}}},
                        {"started_at_utc", "2026-01-01T00:00:00+00:00"},
                        {"steps_file", "raw_steps.jsonl"},
                        {"step_count", o.steps},
                        {"result_ref", result_ref},
                        {"metadata", o.nulls ? Json::object() : Json{{"run_label", "x"}, {"teacher", "oracle_geometry"}}},
                        {"finalized_at_utc", "2026-01-01T00:01:00+00:00"}};
    const std::string man = records::canonical_json(manifest) + "\n";
    write_bytes(dir / "episode.json", man);
    checksums["episode.json"] = Json{{"sha256", records::sha256_hex(man)}, {"size_bytes", man.size()}};
    checksums["raw_steps.jsonl"] = Json{{"sha256", records::sha256_hex(lines)}, {"size_bytes", lines.size()}};
    const Json complete{{"schema_version", "se_hwm_learning_record/v1"}, {"episode_id", eid}, {"step_count", o.steps},
                        {"checksums", checksums}, {"completed_at_utc", "2026-01-01T00:01:00+00:00"}};
    write_bytes(dir / "COMPLETE", records::canonical_json(complete) + "\n");
    return dir;
  }
};

std::string eid(char c) { return std::string(24, c); }

/// Runs the test body with the working directory set to `dir` (the release resolves a relative
/// result path against it), restoring it afterwards.
struct Cwd {
  fs::path old = fs::current_path();
  explicit Cwd(const fs::path& dir) { fs::current_path(dir); }
  ~Cwd() { fs::current_path(old); }
};

std::vector<std::string> lines_of(const fs::path& p) {
  std::vector<std::string> out;
  for_each_line(p, [&](std::string_view l, std::size_t) { out.emplace_back(l); });
  return out;
}

}  // namespace

TEST_CASE("a release-shaped store passes through reader, derive, admit and merge", "[admit][interop]") {
  const fs::path base = failbank::test::fresh_dir("interop-release");
  ReleaseStore st{base / "store"};
  ReleaseStore::Options o;
  o.offset = 0;
  st.episode(eid('a'), o);                 // absolute result path, every field present
  o = {};
  o.offset = 1;
  o.result = "rel";                        // relative to the cwd, as the release's rollout writes it
  o.success = false;
  st.episode(eid('b'), o);
  o = {};
  o.offset = 2;
  o.nulls = true;                          // Optional fields null, metadata {}
  o.cost_only = true;                      // runtime_info with only the cost
  st.episode(eid('c'), o);
  o = {};
  o.offset = 0;
  o.result = "inline";                     // the release's inline result: path "result.json"
  o.no_barrier = true;
  st.episode(eid('d'), o);

  const Cwd cwd(base);
  {
    records::ReaderOptions ro;
    ro.verify_blobs = true;  // every nbytes is the release's (data bytes)
    records::StoreReader reader(st.root, ro);
    const auto [eps, scan] = reader.load_all();
    for (const auto& r : scan.refusals) INFO(r.message());
    REQUIRE(scan.refusals.empty());
    REQUIRE(eps.size() == 4);
    const auto& c = eps[2];
    CHECK_FALSE(c.manifest.seed.has_value());
    CHECK_FALSE(c.steps[0].infer_call_index.has_value());
    CHECK_FALSE(c.steps[0].nominal_action_chunk_ref.has_value());
    CHECK_FALSE(c.steps[0].runtime_info.cost_pair_min_distance.has_value());
    CHECK(c.steps[1].runtime_info.cost_pair_min_distance.has_value());
  }
  const auto sum = derive_store(st.root);
  for (const auto& r : sum.refusals) INFO(r);
  REQUIRE(sum.refusals.empty());
  REQUIRE(sum.episodes == 4);
  REQUIRE(sum.records == 80);
  // The null fields pass through as null (the release's build_derived copies them).
  bool saw_null = false;
  for (const auto& l : lines_of(fold_dir(st.root, "0") / "train.jsonl")) {
    const Json j = Json::parse(l);
    if (j["episode_id"] != eid('c')) continue;
    CHECK(j["infer_call_index"].is_null());
    CHECK(j["nominal_action_chunk_ref"].is_null());
    saw_null = true;
  }
  CHECK(saw_null);
  const auto adm = admit_store(st.root, base / "round");
  CHECK(adm.stats.input == 40);
  failbank::bank::MergeOptions mo;
  mo.require_triggered_s1 = false;  // a tiny fixture: the release's bank-level assert is not the point
  const auto m = failbank::bank::merge_bank({{"r1", base / "round"}}, base / "bank", mo);
  CHECK(m.splits[1].records == 40);
}

TEST_CASE("a relative result path is resolved against the cwd, then against the episode folder", "[admit][interop]") {
  const fs::path base = failbank::test::fresh_dir("interop-relpath");
  ReleaseStore st{base / "store"};
  ReleaseStore::Options o;
  o.result = "rel";
  const fs::path dir = st.episode(eid('e'), o);
  const auto manifest = records::StoreReader(st.root).load(dir).episode->manifest;
  {
    const Cwd cwd(base);  // where the release's rollout ran
    CHECK(resolve_outcome(dir, manifest).offset == "0");
  }
  {
    const Cwd cwd(fs::temp_directory_path());  // elsewhere: the file is not found, named with its field
    REQUIRE_THROWS_AS(resolve_outcome(dir, manifest), failbank::format_error);
    try {
      (void)resolve_outcome(dir, manifest);
    } catch (const failbank::format_error& e) {
      CHECK_THAT(e.what(), Catch::Contains("result_ref.path") && Catch::Contains("episode.json"));
    }
  }
  // "result.json" (the release's inline form) is not in the cwd: the episode folder has it.
  o.result = "inline";
  const fs::path inl = st.episode(eid('f'), o);
  const Cwd cwd(fs::temp_directory_path());
  const auto man2 = records::StoreReader(st.root).load(inl).episode->manifest;
  REQUIRE(man2.result_ref);
  CHECK(man2.result_ref->path == "result.json");
  CHECK(resolve_outcome(inl, man2).offset == "0");
}

TEST_CASE("truly invalid release-shaped stores still fail closed naming path and field", "[admit][interop]") {
  const fs::path base = failbank::test::fresh_dir("interop-invalid");
  ReleaseStore st{base / "store"};
  const fs::path good = st.episode(eid('g'), {});

  auto rewrite_steps = [&](const fs::path& dir, const std::string& from, const std::string& to) {
    std::string lines = slurp(dir / "raw_steps.jsonl");
    const auto at = lines.find(from);
    REQUIRE(at != std::string::npos);
    lines.replace(at, from.size(), to);
    write_bytes(dir / "raw_steps.jsonl", lines);
    Json c = Json::parse(slurp(dir / "COMPLETE"));
    c["checksums"]["raw_steps.jsonl"] = Json{{"sha256", records::sha256_hex(lines)}, {"size_bytes", lines.size()}};
    write_bytes(dir / "COMPLETE", records::canonical_json(c) + "\n");
  };
  records::ReaderOptions ro;
  ro.verify_blobs = true;
  SECTION("runtime_info without cost") {
    rewrite_steps(good, "\"runtime_info\":{\"cost\":0.0,", "\"runtime_info\":{");
    const auto l = records::StoreReader(st.root, ro).load(good);
    REQUIRE(l.refusal);
    CHECK_THAT(l.refusal->message(), Catch::Contains("raw_steps.jsonl") && Catch::Contains("runtime_info.cost") &&
                                         Catch::Contains("row 0"));
  }
  SECTION("infer_call_index of the wrong type") {
    rewrite_steps(good, "\"infer_call_index\":0,", "\"infer_call_index\":\"0\",");
    const auto l = records::StoreReader(st.root, ro).load(good);
    REQUIRE(l.refusal);
    CHECK_THAT(l.refusal->message(), Catch::Contains("infer_call_index"));
  }
  SECTION("an nbytes that is neither the data bytes nor the file size") {
    rewrite_steps(good, "\"nbytes\":56", "\"nbytes\":57");
    const auto l = records::StoreReader(st.root, ro).load(good);
    REQUIRE(l.refusal);
    CHECK_THAT(l.refusal->message(), Catch::Contains("nominal_action_chunk_ref") && Catch::Contains("nbytes"));
  }
  SECTION("a result file that does not match its checksum") {
    const Json man = Json::parse(slurp(good / "episode.json"));
    write_bytes(man["result_ref"]["path"].get<std::string>(), "{\"init_state_offset\":9,\"episodes\":[{\"success\":true}]}");
    const auto l = records::StoreReader(st.root).load(good);
    REQUIRE(l.episode);
    try {
      (void)resolve_outcome(good, l.episode->manifest);
      FAIL("no throw");
    } catch (const failbank::format_error& e) {
      CHECK_THAT(e.what(), Catch::Contains("result_ref.sha256") && Catch::Contains("result.json"));
    }
  }
}

TEST_CASE("blob nbytes: written in the release's meaning, both meanings read", "[records][interop]") {
  const fs::path base = failbank::test::fresh_dir("interop-nbytes");
  records::BlobStore blobs(base / "blobs", records::BlobStoreOptions{false});
  const std::vector<float> v(12, 0.5f);
  const records::BlobRef ref = blobs.put(records::make_npy<float>({3, 4}, v));
  CHECK(ref.nbytes == 48);  // numpy's a.nbytes, not the 176-byte file
  const std::int64_t file_size = static_cast<std::int64_t>(fs::file_size(base / "blobs" / ref.path));
  CHECK(file_size == 128 + 48);
  CHECK(blobs.check(ref).empty());
  CHECK(blobs.get(ref).shape == std::vector<std::int64_t>{3, 4});
  records::BlobRef old = ref;  // a reference written before the change: the file size
  old.nbytes = file_size;
  CHECK(blobs.check(old).empty());
  CHECK_NOTHROW(blobs.get(old));
  records::BlobRef bad = ref;
  bad.nbytes = 47;
  CHECK_FALSE(blobs.check(bad).empty());
  CHECK_THROWS_AS(blobs.get(bad), failbank::format_error);
  CHECK_THROWS_AS(blobs.get(std::optional<records::BlobRef>{}), failbank::format_error);
}

TEST_CASE("our writer's stores carry what the release's Stage 2a reads", "[records][interop]") {
  const fs::path root = failbank::test::fresh_dir("interop-writer");
  records::synthetic::StoreSpec sp;
  sp.episodes = 2;
  sp.steps_per_episode = 5;
  sp.image_side = 4;
  sp.distinct_blobs_per_episode = 1;
  records::synthetic::write_store(root, sp);
  for (const auto& dir : records::StoreReader(root).episode_dirs()) {
    const std::string man = slurp(dir / "episode.json");
    REQUIRE(man.back() == '\n');
    REQUIRE(slurp(dir / "COMPLETE").back() == '\n');
    const Json j = Json::parse(man);
    CHECK(records::canonical_json(j) + "\n" == man);
    const Json& rr = j["result_ref"];
    REQUIRE(rr.is_object());
    const fs::path rp = rr["path"].get<std::string>();
    CHECK(rp.is_absolute());
    const std::string result = slurp(rp);
    CHECK(records::sha256_hex(result) == rr["sha256"]);
    CHECK(Json::parse(result)["init_state_offset"].is_number_integer());  // top level, where the release reads it
    for (const auto& l : lines_of(dir / "raw_steps.jsonl")) {
      const Json s = Json::parse(l);
      for (const auto& [k, b] : s["model_input_refs"].items()) {
        std::int64_t n = 1;
        for (const auto& dim : b["shape"]) n *= dim.get<std::int64_t>();
        CHECK(b["nbytes"] == n * static_cast<std::int64_t>(records::detail::npy_itemsize(b["dtype"].get<std::string>())));
      }
    }
  }
  // An inline result gets a non-null result_ref: absolute final path, sha256 of its bytes.
  records::EpisodeRaw h = records::synthetic::make_episode_header(sp, 9);
  h.result_ref.reset();
  records::EpisodeWriter w(root, h, records::EpisodeWriterOptions{false});
  const fs::path dir = w.commit(Json{{"init_state_offset", 4}, {"episodes", Json::array({Json{{"success", true}}})}});
  const Json man = Json::parse(slurp(dir / "episode.json"));
  CHECK(man["result_ref"]["path"] == (fs::absolute(dir) / "result.json").string());
  CHECK(man["result_ref"]["source"] == "inline");
  const std::string rtext = slurp(dir / "result.json");
  CHECK(rtext.back() == '\n');
  CHECK(man["result_ref"]["sha256"] == records::sha256_hex(rtext));
  const auto l = records::StoreReader(root).load(dir);
  REQUIRE(l.episode);
  CHECK(resolve_outcome(*l.episode).offset == "4");
}

TEST_CASE("release-compat derive writes the release's JSON types and manifest", "[admit][interop]") {
  const fs::path base = failbank::test::fresh_dir("interop-types");
  ReleaseStore st{base / "store"};
  ReleaseStore::Options o;
  o.no_barrier = true;  // no finite barrier in any window
  o.offset = 1;
  o.steps = 6;
  st.episode(eid('h'), o);
  o.no_barrier = false;
  o.offset = 0;
  st.episode(eid('i'), o);
  const fs::path paper = base / "paper", rel = base / "rel";
  derive_store(st.root, {}, paper);
  DeriveOptions ro;
  ro.thresholds = release_thresholds();
  derive_store(st.root, ro, rel);
  const auto pl = lines_of(fold_dir(paper, "0") / "train.jsonl");
  const auto rl = lines_of(fold_dir(rel, "0") / "train.jsonl");
  REQUIRE(pl.size() == 6);
  REQUIRE(rl.size() == 6);
  for (std::size_t i = 0; i < 6; ++i) {
    const Json p = Json::parse(pl[i]), r = Json::parse(rl[i]);
    CHECK(p["outcomes"]["H4"]["margin_delta"].is_null());
    CHECK(r["outcomes"]["H4"]["margin_delta"] == 0.0);
    CHECK(r["outcomes"]["H4"]["margin_delta"].is_number_float());
    CHECK(p["teacher"]["recovery"].is_number_float());
    CHECK(r["teacher"]["recovery"].is_boolean());
  }
  // The last row's empty aftermath: Python's sum([]) is the int 0.
  CHECK_THAT(rl.back(), Catch::Contains("\"progress_delta\":0,\"recovery\":false"));
  CHECK_THAT(pl.back(), Catch::Contains("\"progress_delta\":0.0,\"recovery\":false"));
  // The manifest as json.dumps(indent=2, sort_keys=True) writes it: no final newline.
  const std::string want =
      "{\n"
      "  \"heldout_offset\": \"0\",\n"
      "  \"outcome_filter\": \"DISABLED -- failures are the point of this collection\",\n"
      "  \"risk_threshold\": 0.1087,\n"
      "  \"schema_version\": \"se_hwm_derived_record/v1\",\n"
      "  \"stage_counts_train\": {\n"
      "    \"NO_RISK\": 6\n"
      "  },\n"
      "  \"train_records\": 6,\n"
      "  \"train_triggered\": 2,\n"
      "  \"validation_records\": 6\n"
      "}";
  CHECK(slurp(fold_dir(rel, "0") / "manifest.json") == want);
  CHECK(slurp(fold_dir(paper, "0") / "manifest.json").back() == '\n');
}

TEST_CASE("python_dumps spells lines as Python's default json.dumps", "[records][interop]") {
  auto dumps = [](std::string_view line, std::vector<records::PythonDumpsSet> sets = {}) {
    std::string out;
    records::append_python_dumps(out, line, sets);
    return out;
  };
  CHECK(dumps(R"({"a":1,"b":[1.0,-0.5,[]],"c":{"d":"x","e":{}},"f":null,"g":true})") ==
        R"({"a": 1, "b": [1.0, -0.5, []], "c": {"d": "x", "e": {}}, "f": null, "g": true})");
  // Spellings json.loads + json.dumps change: whitespace, float digits, -0, escapes, raw UTF-8.
  CHECK(dumps("{ \"x\" : 1E5 , \"y\":0.10,\"z\":-0,\"w\":-0.0}") == R"({"x": 100000.0, "y": 0.1, "z": 0, "w": -0.0})");
  CHECK(dumps(R"({"s":"a\/b\u00E9"})") == R"({"s": "a/b\u00e9"})");
  CHECK(dumps("{\"s\":\"\xc3\xa9\x7f\"}") == R"({"s": "\u00e9\u007f"})");
  // r[k] = v: in place when present, appended when absent.
  CHECK(dumps(R"({"a":[1.0,2.0],"b":2})", {{"a", "[0.5]"}}) == R"({"a": [0.5], "b": 2})");
  CHECK(dumps(R"({"a":1})", {{"bank_round", "\"r1\""}}) == R"({"a": 1, "bank_round": "r1"})");
  CHECK(dumps(R"({})", {{"bank_round", "\"r1\""}}) == R"({"bank_round": "r1"})");
  CHECK_THROWS_AS(dumps(R"({"a":1)"), failbank::format_error);
  CHECK_THROWS_AS(dumps(R"([1])"), failbank::format_error);
}

TEST_CASE("release-compat admit and merge write Python's json.dumps of each record", "[admit][interop][python]") {
  const fs::path base = failbank::test::fresh_dir("interop-dumps");
  records::synthetic::StoreSpec sp;
  sp.episodes = 12;
  sp.steps_per_episode = 100;
  sp.image_side = 4;
  sp.distinct_blobs_per_episode = 1;
  sp.seed = 3;  // a store with anchored (triggered NO_RISK) records
  records::synthetic::write_store(base / "store", sp);
  DeriveOptions dopt;
  dopt.thresholds = release_thresholds();
  derive_store(base / "store", dopt);
  AdmitConfig cfg;
  cfg.thresholds.release_json_types = true;
  const auto adm = admit_store(base / "store", base / "round", "offset_0", cfg);
  REQUIRE(adm.stats.anchored > 0);
  CHECK_FALSE(fs::exists(base / "round" / "derived" / "folds" / "offset_0" / "admission.json"));
  failbank::bank::MergeOptions mo;
  mo.release_json = true;
  failbank::bank::merge_bank({{"r1", base / "store"}}, base / "bank", mo);
  // The oracle: Python's own json module on the input lines (the release's rewrite, not its code).
  const auto r = failbank::test::run_python(base, R"PY(
import json, math, sys
base = sys.argv[0].rsplit('/', 1)[0]
fold = lambda root: f'{base}/{root}/derived/folds/offset_0/'
src = [json.loads(l) for l in open(fold('store') + 'train.jsonl')]
clip = lambda nom: [max(-1.0, min(1.0, float(x))) for x in nom[:3]]
want = []
for r in src:   # the release's gate (keep_record) and s1s2 anchoring, written as build_round does
    st = r['curriculum_stage']
    if st in ('POST_crossing', 'S3_emergency'): continue
    if not r['eventual_success'] and (st != 'S1_early' or not r['formal_projection']['triggered']
                                      or math.dist(clip(r['nominal_action']), r['executed_action'][:3]) <= 1e-9): continue
    if r['formal_projection']['triggered'] and st not in ('S1_early', 'S2_mid'):
        new = list(r['executed_action']); new[:3] = clip(r['nominal_action']); r['executed_action'] = new
    want.append(json.dumps(r) + '\n')
assert open(fold('round') + 'train.jsonl').read() == ''.join(want), 'admit train'
val = ''.join(json.dumps(json.loads(l)) + '\n' for l in open(fold('store') + 'validation.jsonl'))
assert open(fold('round') + 'validation.jsonl').read() == val, 'admit validation'
for split in ('train.jsonl', 'validation.jsonl'):
    rows = [json.loads(l) for l in open(fold('store') + split)]
    for r in rows: r['bank_round'] = 'r1'
    assert open(fold('bank') + split).read() == ''.join(json.dumps(r) + '\n' for r in rows), 'merge ' + split
print('dumps ok', len(want))
)PY");
  INFO(r.out);
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("dumps ok"));
}

// The fused derive+admit pass (run_pipeline with a FusedAdmission) writes the round admit_store
// writes from the same pass's derived folds, in the paper's spelling and, with the admission's
// release_json_types, in the release's (json.dumps lines, anchored targets in place).
TEST_CASE("the fused derive+admit round equals admit_store's round in both spellings", "[admit][interop]") {
  const fs::path base = failbank::test::fresh_dir("interop-fused");
  records::synthetic::StoreSpec sp;
  sp.episodes = 12;
  sp.steps_per_episode = 100;
  sp.image_side = 4;
  sp.distinct_blobs_per_episode = 1;
  sp.seed = 3;  // a store with anchored (triggered NO_RISK) records
  records::synthetic::write_store(base / "store", sp);
  for (const bool release : {false, true}) {
    INFO("release spelling " << release);
    const std::string tag = release ? "rel" : "paper";
    DeriveOptions dopt;
    dopt.threads = 2;
    if (release) dopt.thresholds = release_thresholds();
    AdmitConfig cfg;
    cfg.thresholds = dopt.thresholds;
    const FusedAdmission fused{cfg, base / ("fused-round-" + tag)};
    const PipelineSummary p = run_pipeline(base / "store", dopt, base / ("fused-derived-" + tag), &fused);
    REQUIRE(p.admit.size() == 1);
    REQUIRE(p.admit[0].anchored > 0);
    const auto alone = admit_store(base / ("fused-derived-" + tag), base / ("alone-round-" + tag), "offset_0", cfg);
    CHECK(alone.stats.kept == p.admit[0].kept);
    for (const char* split : {"train.jsonl", "validation.jsonl", "manifest.json"}) {
      INFO(split);
      const std::string fused_bytes = slurp(fold_dir(base / ("fused-round-" + tag), "0") / split);
      CHECK(fused_bytes == slurp(fold_dir(base / ("alone-round-" + tag), "0") / split));
      if (release && std::string(split) != "manifest.json")
        CHECK_THAT(fused_bytes, Catch::Contains("\"episode_id\": \""));  // json.dumps' ": "
    }
  }
}

// admit --release-compat re-spells a line by copying it with json.dumps' separators when the
// derived parser found every number Python-spelled (append_python_dumps_plain); any other line
// takes the token-by-token path. Both must give append_python_dumps' bytes, and the check must
// see each spelling json.dumps changes.
TEST_CASE("the plain json.dumps re-spelling equals the token-by-token one", "[admit][interop]") {
  const fs::path base = failbank::test::fresh_dir("interop-plain-dumps");
  records::synthetic::StoreSpec sp;
  sp.episodes = 6;
  sp.steps_per_episode = 60;
  sp.image_side = 4;
  sp.distinct_blobs_per_episode = 1;
  sp.seed = 3;
  records::synthetic::write_store(base / "store", sp);
  DeriveOptions paper_opt, release_opt;
  release_opt.thresholds = release_thresholds();
  derive_store(base / "store", paper_opt, base / "paper");
  derive_store(base / "store", release_opt, base / "rel");
  const failbank::ErrorSite site{"train.jsonl", "line 1", ""};
  // admit_store's choice (the canonical reader, else the general parser; the plain copy when
  // the numbers are Python-spelled), returning whether the plain copy was taken.
  auto respell = [&](const std::string& line, std::string& out) {
    records::DerivedRecord d;
    bool spelled = false;
    if (!try_parse_canonical_derived(line, d, &spelled)) parse_derived_record_into(line, site, d, &spelled);
    out.clear();
    if (spelled && records::append_python_dumps_plain(out, line)) return true;
    out.clear();
    records::append_python_dumps(out, line, {}, site);
    return false;
  };
  std::vector<std::string> lines = lines_of(fold_dir(base / "paper", "0") / "train.jsonl");
  for (const auto& l : lines_of(fold_dir(base / "rel", "0") / "train.jsonl")) lines.push_back(l);
  REQUIRE(lines.size() > 500);
  std::string got, want;
  for (const auto& l : lines) {
    want.clear();
    records::append_python_dumps(want, l, {}, site);
    REQUIRE(respell(l, got));  // our writer's lines are Python-spelled throughout
    REQUIRE(got == want);
  }
  // Edits of one line: whether the plain copy may be taken, and the bytes either way.
  const std::string& line = lines.front();
  REQUIRE(line.back() == '}');
  const std::string head = line.substr(0, line.size() - 1);
  const std::string rt = "\"risk_threshold\":0.1087";
  REQUIRE(line.find(rt) != std::string::npos);
  auto replaced = [&](const std::string& with) {
    std::string s = line;
    s.replace(s.find(rt), rt.size(), with);
    return s;
  };
  const std::vector<std::pair<std::string, bool>> edits = {
      {replaced("\"risk_threshold\":0.10870"), false},            // not the shortest repr
      {replaced("\"risk_threshold\":1.087e-1"), false},           // an exponent repr does not use
      {replaced("\"risk_threshold\":1.087E-01"), false},
      {head + ",\"zz_extra\":-0}", false},                        // json.loads gives the int 0
      {head + ",\"zz_extra\":-0.0}", false},                      // repr keeps the sign; the memo does not spell it
      {head + ",\"zz_extra\":1e+16}", true},                      // repr(1e16)
      {head + ",\"zz_extra\":1e-05}", true},                      // repr(1e-05)
      {head + ",\"zz_extra\":[1,2.5,null,true,{}]}", true},
      {head + ",\"zz_extra\":\"a\\u00e9\\\"\"}", false},          // escapes: re-escaped by json.dumps
      {head + ",\"zz_extra\":\"caf\xc3\xa9\"}", false},            // raw UTF-8: escaped by ensure_ascii
      {head + ",\"zz_extra\":\"del\x7f\"}", false},                // DEL: escaped
      {head + " , \"zz_extra\" : [ 1 ,\t2 ] }", true},             // whitespace: dropped, separators spelled
  };
  for (const auto& [edited, plain] : edits) {
    INFO(edited.substr(edited.size() - 60));
    want.clear();
    records::append_python_dumps(want, edited, {}, site);
    CHECK(respell(edited, got) == plain);
    CHECK(got == want);
  }
}

// admit's fast parser (try_parse_canonical_derived) reads exactly what the general parser
// reads, or declines: on derive's own lines (both modes, with and without bank_round), on
// edits json.dumps or the canonical form would not keep, and on random byte corruptions.
TEST_CASE("the canonical derived parser reads what the general parser reads, or declines", "[admit][interop]") {
  const fs::path base = failbank::test::fresh_dir("interop-canonical-derived");
  records::synthetic::StoreSpec sp;
  sp.episodes = 6;
  sp.steps_per_episode = 60;
  sp.image_side = 4;
  sp.distinct_blobs_per_episode = 1;
  sp.seed = 5;
  records::synthetic::write_store(base / "store", sp);
  DeriveOptions release_opt;
  release_opt.thresholds = release_thresholds();
  derive_store(base / "store", {}, base / "paper");
  derive_store(base / "store", release_opt, base / "rel");
  std::vector<std::string> lines = lines_of(fold_dir(base / "paper", "0") / "train.jsonl");
  for (const auto& l : lines_of(fold_dir(base / "rel", "0") / "validation.jsonl")) lines.push_back(l);
  const std::size_t plain_lines = lines.size();
  for (std::size_t i = 0; i < 40; ++i) {  // merged records: bank_round after aftermath
    std::string l = lines[i];
    const auto at = l.find("},\"curriculum_stage\"");
    REQUIRE(at != std::string::npos);
    l.insert(at + 2, i % 2 ? "\"bank_round\":\"r1\"," : "\"bank_round\":null,");
    lines.push_back(l);
  }
  const failbank::ErrorSite site{"train.jsonl", "line 1", ""};
  auto general = [&](const std::string& l, records::DerivedRecord& d) {
    try {
      parse_derived_record_into(l, site, d);
      return true;
    } catch (const failbank::format_error&) {
      return false;
    }
  };
  records::DerivedRecord fast, slow;
  for (std::size_t i = 0; i < lines.size(); ++i) {
    INFO(lines[i]);
    REQUIRE(general(lines[i], slow));
    REQUIRE(try_parse_canonical_derived(lines[i], fast));
    REQUIRE(fast == slow);
    CHECK(fast.bank_round.has_value() == (i >= plain_lines && i % 2 == 1));
  }
  // Valid JSON the fast path must leave to the general parser.
  const std::string& line = lines.front();
  const std::string rt = "\"risk_threshold\":0.1087";
  REQUIRE(line.find(rt) != std::string::npos);
  auto replaced = [&](const std::string& from, const std::string& to) {
    std::string s = line;
    const auto at = s.find(from);
    REQUIRE(at != std::string::npos);
    s.replace(at, from.size(), to);
    return s;
  };
  // Canonical but not what json.dumps writes: read, and the spelling check says so.
  for (const std::string& edited : {
           replaced(rt, "\"risk_threshold\":0.10870"),                  // not the repr
           replaced(rt, "\"risk_threshold\":1.087e-1"),
           replaced(rt, "\"risk_threshold\":1.087E-01"),
           replaced(rt, "\"risk_threshold\":-0.0"),                     // repr keeps the sign; the memo does not spell it
           replaced("\"k\":8", "\"k\":-0"),                             // json.loads gives the int 0
       }) {
    INFO(edited);
    bool spelled = true;
    REQUIRE(try_parse_canonical_derived(edited, fast, &spelled));
    CHECK_FALSE(spelled);
    REQUIRE(general(edited, slow));
    CHECK(fast == slow);
  }
  bool spelled = false;
  REQUIRE(try_parse_canonical_derived(line, fast, &spelled));
  CHECK(spelled);
  for (const std::string& edited : {
           replaced(rt, "\"risk_threshold\": 0.1087"),                  // whitespace
           replaced("\"step_index\":", "\"step_index\":-0,\"zz\":"),    // an unknown key
           [&] {  // an integer offset
             std::string s = line;
             const auto at = s.find("\"offset\":\"");
             REQUIRE(at != std::string::npos);
             s.erase(s.find('"', at + 10), 1);  // the closing quote of the value
             s.erase(at + 9, 1);                // its opening quote
             return s;
           }(),
           replaced("\"quiet\":", "\"quiet\":true,\"quiet\":"),          // a repeated key
           replaced("\"schema_version\":\"se_hwm_derived_record/v1\"", "\"schema_version\":\"se_hwm_derived_record/v2\""),
           replaced("\"curriculum_stage\":\"", "\"curriculum_stage\":\"\\u0053"),  // an escape
       }) {
    INFO(edited);
    CHECK_FALSE(try_parse_canonical_derived(edited, fast));
  }
  // Random corruptions: whatever the fast path accepts, the general parser accepts with the same record.
  failbank::Rng rng(1313);
  const std::string alphabet = "0123456789.eE-+,:{}[]\" a\\nul\x7f";
  std::size_t accepted = 0;
  for (int trial = 0; trial < 4000; ++trial) {
    std::string s = lines[rng.uniform_index(lines.size())];
    const auto pos = rng.uniform_index(s.size());
    switch (rng.uniform_index(3)) {
      case 0: s[pos] = alphabet[rng.uniform_index(alphabet.size())]; break;
      case 1: s.erase(pos, 1); break;
      default: s.insert(pos, 1, alphabet[rng.uniform_index(alphabet.size())]); break;
    }
    if (!try_parse_canonical_derived(s, fast)) continue;
    ++accepted;
    INFO(s);
    REQUIRE(general(s, slow));
    REQUIRE(fast == slow);
  }
  CHECK(accepted > 100);  // digit edits that stay Python-spelled are read, not just refused
}
