#pragma once
// The record schema v1 of the authors' release (reference-implementation.md §3.2, §3.4) as C++
// value types, and the ONE place where honest C++ names meet the schema's historical JSON keys.
//
// The biggest trap of the schema (§9 trap 1): the key `executed_action` holds the teacher's
// proposal ã_t, not the action the environment executed (in observe-only mode the env executed
// `nominal_action`). Here that field is called `teacher_target`; every other name follows the
// schema. All key strings live in `keys::` below; to_json/from_json use nothing else.
//
// Parsing: `parse_*(json, site)` throw failbank::format_error naming file / record / field. The
// ADL `from_json` overloads exist so `j.get<RawStep>()` works; they report no file.
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "failbank/core/compilation.hpp"
#include "failbank/core/error.hpp"
#include "failbank/core/types.hpp"

namespace failbank::records {

using Json = nlohmann::json;

/// Schema tags (reference-implementation.md §3.2, §3.4).
inline constexpr std::string_view kRawSchemaVersion = "se_hwm_learning_record/v1";
inline constexpr std::string_view kDerivedSchemaVersion = "se_hwm_derived_record/v1";
/// Stage 2a teacher-score formula tag (§3.4).
inline constexpr std::string_view kTeacherFormulaVersion = "observable_teacher_v2";
/// Design-time collision-warning line of the release (§4.1): risk distance < 0.1087 m.
inline constexpr double kDefaultRiskThreshold = 0.1087;

// ---- the key map: C++ name -> schema key --------------------------------------------------------
namespace keys {
// RawStep (§3.2)
inline constexpr const char* schema_version = "schema_version";
inline constexpr const char* episode_id = "episode_id";
inline constexpr const char* step_index = "step_index";
inline constexpr const char* infer_call_index = "infer_call_index";
inline constexpr const char* task_description = "task_description";
inline constexpr const char* raw_observation_refs = "raw_observation_refs";
inline constexpr const char* model_input_refs = "model_input_refs";
inline constexpr const char* nominal_action_chunk_ref = "nominal_action_chunk_ref";
inline constexpr const char* nominal_action = "nominal_action";
/// The teacher's proposal ã_t is stored under the release's misleading historical key.
inline constexpr const char* teacher_target = "executed_action";
inline constexpr const char* formal_projection = "formal_projection";
inline constexpr const char* projection_candidates = "projection_candidates";
inline constexpr const char* progress_pre = "progress_pre";
inline constexpr const char* progress_post = "progress_post";
inline constexpr const char* progress_delta = "progress_delta";
inline constexpr const char* goal = "goal";
inline constexpr const char* object_positions = "object_positions";
inline constexpr const char* reward = "reward";
inline constexpr const char* done = "done";
inline constexpr const char* runtime_info = "runtime_info";
inline constexpr const char* recorder_diagnostics = "recorder_diagnostics";
// BlobRef (§3.1)
inline constexpr const char* kind = "kind";
inline constexpr const char* sha256 = "sha256";
inline constexpr const char* path = "path";
inline constexpr const char* dtype = "dtype";
inline constexpr const char* shape = "shape";
inline constexpr const char* nbytes = "nbytes";
// formal projection / candidates (§2.6, §2.7)
inline constexpr const char* translation = "translation";
inline constexpr const char* min_barrier = "min_barrier";
inline constexpr const char* active_constraints = "active_constraints";
inline constexpr const char* status = "status";
inline constexpr const char* triggered = "triggered";
inline constexpr const char* name = "name";
inline constexpr const char* full_action = "full_action";
inline constexpr const char* action_delta_norm = "action_delta_norm";
inline constexpr const char* qp_executed = "qp_executed";
inline constexpr const char* reused_formal_result = "reused_formal_result";
inline constexpr const char* parameters = "parameters";
// goal
inline constexpr const char* object = "object";
inline constexpr const char* region_center = "region_center";
inline constexpr const char* region_extent = "region_extent";
// runtime_info
inline constexpr const char* cost = "cost";
inline constexpr const char* cost_pair_min_distance = "cost_pair_min_distance";
inline constexpr const char* cost_pair_min_name = "cost_pair_min_name";
inline constexpr const char* cost_pair_contacts = "cost_pair_contacts";
inline constexpr const char* cost_pair_count = "cost_pair_count";
inline constexpr const char* shield_observe_only = "shield_observe_only";
// EpisodeRaw (§3.2 end)
inline constexpr const char* seed = "seed";
inline constexpr const char* runtime_method = "runtime_method";
inline constexpr const char* config = "config";
inline constexpr const char* candidate_set = "candidate_set";
inline constexpr const char* oracle_radius = "oracle_radius";
inline constexpr const char* started_at_utc = "started_at_utc";
inline constexpr const char* steps_file = "steps_file";
inline constexpr const char* step_count = "step_count";
inline constexpr const char* result_ref = "result_ref";
inline constexpr const char* source = "source";
inline constexpr const char* metadata = "metadata";
inline constexpr const char* run_label = "run_label";
inline constexpr const char* task_suite = "task_suite";
inline constexpr const char* teacher = "teacher";
inline constexpr const char* observe_only = "observe_only";
inline constexpr const char* failbank_version = "failbank_version";
inline constexpr const char* barrier_scale = "barrier_scale";
inline constexpr const char* finalized_at_utc = "finalized_at_utc";
// DerivedRecord (§3.4)
inline constexpr const char* record_id = "record_id";
inline constexpr const char* offset = "offset";
inline constexpr const char* observation_refs = "observation_refs";
inline constexpr const char* outcomes = "outcomes";
inline constexpr const char* horizon = "horizon";
inline constexpr const char* available_steps = "available_steps";
inline constexpr const char* any_cost = "any_cost";
inline constexpr const char* margin_delta = "margin_delta";
inline constexpr const char* trigger_count = "trigger_count";
inline constexpr const char* aftermath = "aftermath";
inline constexpr const char* k = "k";
inline constexpr const char* repeated_trigger_rate = "repeated_trigger_rate";
inline constexpr const char* stalled = "stalled";
inline constexpr const char* recovery = "recovery";
inline constexpr const char* eventual_success = "eventual_success";
inline constexpr const char* formula_version = "formula_version";
inline constexpr const char* gate = "gate";
inline constexpr const char* score = "score";
inline constexpr const char* bucket = "bucket";
inline constexpr const char* weight = "weight";
inline constexpr const char* forward_safety = "forward_safety";
inline constexpr const char* forward_min_barrier_h1 = "forward_min_barrier_h1";
inline constexpr const char* progress_preservation = "progress_preservation";
inline constexpr const char* uses_critic_prediction = "uses_critic_prediction";
inline constexpr const char* quiet = "quiet";
inline constexpr const char* steps_to_first_risk = "steps_to_first_risk";
inline constexpr const char* curriculum_stage = "curriculum_stage";
inline constexpr const char* risk_threshold = "risk_threshold";
inline constexpr const char* bank_round = "bank_round";
// outcome window names
inline constexpr const char* H1 = "H1";
inline constexpr const char* H2 = "H2";
inline constexpr const char* H4 = "H4";
}  // namespace keys

// ---- value types ---------------------------------------------------------------------------------

/// A reference to a content-addressed `.npy` blob (§3.1): `path` is relative to `blobs/`
/// ("ab/ab…ef.npy"), `sha256` is of the file bytes, `dtype` a numpy dtype string ("<f8", "|u1").
struct BlobRef {
  std::string kind = "npy";
  std::string sha256;
  std::string path;
  std::string dtype;
  std::vector<std::int64_t> shape;
  std::int64_t nbytes = 0;
  friend bool operator==(const BlobRef&, const BlobRef&) = default;
};

/// Observation key -> blob (std::map: the canonical JSON sorts keys anyway).
using BlobRefMap = std::map<std::string, BlobRef>;

/// The teacher's (formal) projection of step t (§2.7): translation it proposed, the minimum barrier
/// over obstacles at the pre-step eef position (null if no obstacle), active constraint count,
/// the status string ("projected", "nominal_safe", …) and the trigger indicator z_t.
struct FormalProjection {
  Vec3 translation = Vec3::Zero();
  std::optional<double> min_barrier;
  std::int64_t active_constraints = 0;
  std::string status;
  bool triggered = false;
  friend bool operator==(const FormalProjection&, const FormalProjection&) = default;
};

/// One shadow candidate of the registry (§2.6). The list order is part of the schema: it starts
/// "nominal", "late_margin" (the formal candidate). `nominal` has null barrier/active.
struct ProjectionCandidate {
  std::string name;
  Vec3 translation = Vec3::Zero();
  Action full_action = Action::Zero();
  double action_delta_norm = 0.0;  ///< ‖full_action − nominal‖₂ over all 7 dims
  std::optional<double> min_barrier;
  std::optional<std::int64_t> active_constraints;
  std::string status;
  bool qp_executed = false;
  bool reused_formal_result = false;
  Json parameters = Json::object();  ///< free-form {alpha, max_t, eef_r, oracle_r, margin}
  friend bool operator==(const ProjectionCandidate&, const ProjectionCandidate&) = default;
};

/// Names of the formal/identity candidates (§2.6: the formal one keeps its historical name).
inline constexpr std::string_view kNominalCandidate = "nominal";
inline constexpr std::string_view kFormalCandidate = "late_margin";

/// Goal object and its axis-aligned goal rectangle (half-extents), metres.
struct Goal {
  std::string object;
  std::array<double, 2> region_center{0.0, 0.0};
  std::array<double, 2> region_extent{0.0, 0.0};
  friend bool operator==(const Goal&, const Goal&) = default;
};

/// Post-step simulator facts (§3.2). `cost_pair_min_distance` is the risk measure of Stage 2a
/// (§4.1): min centre-to-centre distance (m) over the (object, hazard) cost pairs, 0.0 if none.
/// Only `cost` is always there: the release's rollout writes a runtime_info holding just the cost
/// when its cost-pair snapshot raises (runtime/rollout.py), so every other member may be absent
/// (nullopt; the writer then omits the key, and Stage 2a reads an absent distance as "never
/// crosses", as the release's `d is not None and d < RISK_THRESHOLD` does).
struct RuntimeInfo {
  double cost = 0.0;
  std::optional<double> cost_pair_min_distance = 0.0;
  std::optional<std::string> cost_pair_min_name;  ///< "obj:hazard"; null when there is no pair
  /// Whether the line had the cost_pair_min_name key while the name is null, when that differs
  /// from the writer's rule (the key is written, null, beside a distance, as the release's
  /// rollout writes it): false = a distance without the key, true = a null name without a
  /// distance. nullopt (the rule) for every step that follows it, so a rewrite keeps absent
  /// absent and null null. Ignored while the name has a value (the key is then always written).
  std::optional<bool> cost_pair_min_name_key;
  std::optional<std::int64_t> cost_pair_contacts = 0;
  std::optional<std::int64_t> cost_pair_count = 0;
  std::optional<bool> shield_observe_only = true;
  friend bool operator==(const RuntimeInfo&, const RuntimeInfo&) = default;
};

/// One Stage-1 step record, a line of raw_steps.jsonl (§3.2).
struct RawStep {
  std::string schema_version{kRawSchemaVersion};
  std::string episode_id;
  std::int64_t step_index = 0;        ///< evaluator control step t (starts at 10 in the release)
  /// 0-based capture index (= row at replan 1); Optional in the release's schema (null or absent).
  std::optional<std::int64_t> infer_call_index = 0;
  std::string task_description;
  BlobRefMap raw_observation_refs;
  BlobRefMap model_input_refs;
  /// The full [H,7] chunk the policy returned; Optional in the release's schema (null or absent).
  std::optional<BlobRef> nominal_action_chunk_ref = BlobRef{};
  Action nominal_action = Action::Zero();  ///< a_t = chunk[0], what the env executed (observe-only)
  Action teacher_target = Action::Zero();  ///< ã_t, schema key "executed_action"
  FormalProjection formal_projection;
  std::vector<ProjectionCandidate> projection_candidates;
  double progress_pre = 0.0;   ///< signed planar distance to the goal rectangle (m, < 0 inside)
  double progress_post = 0.0;
  double progress_delta = 0.0;  ///< post − pre (negative = progress)
  Goal goal;
  std::map<std::string, Vec3> object_positions;
  double reward = 0.0;
  bool done = false;
  RuntimeInfo runtime_info;
  Json recorder_diagnostics = Json::object();
  friend bool operator==(const RawStep&, const RawStep&) = default;
};

struct EpisodeConfig {
  std::vector<std::string> candidate_set;
  double oracle_radius = 0.04;  ///< §2.6
  friend bool operator==(const EpisodeConfig&, const EpisodeConfig&) = default;
};

/// Where the cell's result.json lives (absolute path in the release, §3.3) and its checksum.
struct ResultRef {
  std::string path;
  std::string sha256;
  std::string source = "result.json";
  friend bool operator==(const ResultRef&, const ResultRef&) = default;
};

struct EpisodeMetadata {
  std::string run_label;
  std::string task_suite;
  std::string teacher;
  bool observe_only = true;
  std::string failbank_version;
  /// The unit of formal_projection.min_barrier: "metric" (m) or "unitless" (shield::BarrierScale),
  /// declared by the teacher. Absent (the release, older stores) means metric. Written only when set.
  std::optional<std::string> barrier_scale;
  friend bool operator==(const EpisodeMetadata&, const EpisodeMetadata&) = default;
};

/// The episode manifest episode.json (§3.2 end).
struct EpisodeRaw {
  std::string schema_version{kRawSchemaVersion};
  std::string episode_id;
  std::string task_description;
  std::optional<std::int64_t> seed = 0;  ///< Optional in the release's schema (null or absent)
  std::string runtime_method = "formal_late_margin";
  EpisodeConfig config;
  Goal goal;
  std::string started_at_utc;
  std::string steps_file = "raw_steps.jsonl";
  std::int64_t step_count = 0;
  std::optional<ResultRef> result_ref;
  EpisodeMetadata metadata;
  std::string finalized_at_utc;
  friend bool operator==(const EpisodeRaw&, const EpisodeRaw&) = default;
};

/// One outcome window H_h = rows [t, t+h) clipped at the episode end (§4.3).
struct OutcomeWindow {
  std::int64_t horizon = 0;
  std::int64_t available_steps = 0;
  bool any_cost = false;
  std::optional<double> min_barrier;   ///< min of finite barriers in the window; null if none
  std::optional<double> margin_delta;  ///< last − first finite barrier; null if none
  double progress_delta = 0.0;         ///< Σ −progress_delta (positive = progress)
  std::int64_t trigger_count = 0;
  friend bool operator==(const OutcomeWindow&, const OutcomeWindow&) = default;
};

struct Outcomes {
  OutcomeWindow h1, h2, h4;
  friend bool operator==(const Outcomes&, const Outcomes&) = default;
};

/// Aftermath window rows (t, t+k], k = 8 (§4.3).
struct Aftermath {
  std::int64_t k = 8;
  std::int64_t available_steps = 0;
  double repeated_trigger_rate = 0.0;
  double progress_delta = 0.0;
  bool stalled = false;
  bool recovery = false;
  friend bool operator==(const Aftermath&, const Aftermath&) = default;
};

/// The teacher-quality block (§4.4): gate, q, η bucket and the terms s, r, R.
struct TeacherScore {
  std::string formula_version{kTeacherFormulaVersion};
  bool gate = false;
  double score = 0.0;        ///< q
  std::string bucket;        ///< "reject" | "low" | "med" | "high"
  double weight = 0.0;       ///< η
  double forward_safety = 0.0;        ///< s
  std::optional<double> forward_min_barrier_h1;
  double progress_preservation = 0.0; ///< r
  double recovery = 0.0;              ///< R as 0/1
  bool uses_critic_prediction = false;
  friend bool operator==(const TeacherScore&, const TeacherScore&) = default;
};

/// One derived record, a line of derived/folds/offset_<o>/{train,validation}.jsonl (§3.4).
struct DerivedRecord {
  std::string schema_version{kDerivedSchemaVersion};
  std::string record_id;   ///< sha256("{episode_id}|{row}")[:24]
  std::string episode_id;
  std::string offset;      ///< initial-state offset, as a string (fold key)
  std::int64_t step_index = 0;
  std::optional<std::int64_t> infer_call_index = 0;  ///< copied from the raw step (may be null)
  bool triggered = false;  ///< z_t
  BlobRefMap observation_refs;      ///< = RawStep::model_input_refs
  BlobRefMap raw_observation_refs;
  Action nominal_action = Action::Zero();
  Action teacher_target = Action::Zero();  ///< schema key "executed_action"
  std::optional<BlobRef> nominal_action_chunk_ref = BlobRef{};  ///< copied from the raw step (may be null)
  FormalProjection formal_projection;
  Outcomes outcomes;
  Aftermath aftermath;
  bool eventual_success = false;
  TeacherScore teacher;
  bool quiet = true;                 ///< ¬triggered
  std::optional<std::int64_t> steps_to_first_risk;
  std::string curriculum_stage;      ///< S1_early | S2_mid | S3_emergency | POST_crossing | NO_RISK
  double risk_threshold = kDefaultRiskThreshold;
  std::optional<std::string> bank_round;  ///< set by the Stage-3 merge
  friend bool operator==(const DerivedRecord&, const DerivedRecord&) = default;
};

// ---- JSON mapping ---------------------------------------------------------------------------------
namespace detail {

[[noreturn]] inline void bad_field(const ErrorSite& site, std::string_view field, std::string_view what) {
  ErrorSite s = site;
  s.field = s.field.empty() ? std::string(field) : s.field + "." + std::string(field);
  throw format_error(s, what);
}

inline ErrorSite sub(const ErrorSite& site, std::string_view field) {
  ErrorSite s = site;
  s.field = s.field.empty() ? std::string(field) : s.field + "." + std::string(field);
  return s;
}

inline const Json& member(const Json& j, const char* key, const ErrorSite& site) {
  if (!j.is_object()) bad_field(site, key, "expected a JSON object around this field");
  auto it = j.find(key);
  if (it == j.end()) bad_field(site, key, "missing");
  return *it;
}

inline std::string get_string(const Json& j, const char* key, const ErrorSite& site) {
  const Json& v = member(j, key, site);
  if (!v.is_string()) bad_field(site, key, "expected a string");
  return v.get<std::string>();
}

inline std::optional<std::string> get_opt_string(const Json& j, const char* key, const ErrorSite& site) {
  const Json& v = member(j, key, site);
  if (v.is_null()) return std::nullopt;
  if (!v.is_string()) bad_field(site, key, "expected a string or null");
  return v.get<std::string>();
}

inline std::int64_t get_int(const Json& j, const char* key, const ErrorSite& site) {
  const Json& v = member(j, key, site);
  if (!v.is_number_integer()) bad_field(site, key, "expected an integer");
  return v.get<std::int64_t>();
}

inline std::optional<std::int64_t> get_opt_int(const Json& j, const char* key, const ErrorSite& site) {
  const Json& v = member(j, key, site);
  if (v.is_null()) return std::nullopt;
  if (!v.is_number_integer()) bad_field(site, key, "expected an integer or null");
  return v.get<std::int64_t>();
}

inline bool get_bool(const Json& j, const char* key, const ErrorSite& site) {
  const Json& v = member(j, key, site);
  if (!v.is_boolean()) bad_field(site, key, "expected true/false");
  return v.get<bool>();
}

/// Any JSON number (Python writes 0.0 but also ints like 0 where a float is meant).
inline double number_value(const Json& v, const ErrorSite& site, std::string_view key) {
  if (!v.is_number()) bad_field(site, key, "expected a number");
  const double d = v.get<double>();
  if (!std::isfinite(d)) bad_field(site, key, "not finite");
  return d;
}

/// An Optional member of the release's schema: absent and null both give nullopt.
inline const Json* find_optional(const Json& j, const char* key, const ErrorSite& site) {
  if (!j.is_object()) bad_field(site, key, "expected a JSON object around this field");
  auto it = j.find(key);
  if (it == j.end() || it->is_null()) return nullptr;
  return &*it;
}

inline double get_double(const Json& j, const char* key, const ErrorSite& site) {
  return number_value(member(j, key, site), site, key);
}

inline std::optional<double> get_opt_double(const Json& j, const char* key, const ErrorSite& site) {
  const Json& v = member(j, key, site);
  if (v.is_null()) return std::nullopt;
  return number_value(v, site, key);
}

template <int N>
Eigen::Matrix<double, N, 1> vec_value(const Json& v, const ErrorSite& site, std::string_view key) {
  if (!v.is_array() || v.size() != static_cast<std::size_t>(N))
    bad_field(site, key, "expected an array of " + std::to_string(N) + " numbers");
  Eigen::Matrix<double, N, 1> out;
  for (int i = 0; i < N; ++i) out(i) = number_value(v[static_cast<std::size_t>(i)], site, key);
  return out;
}

template <int N>
Eigen::Matrix<double, N, 1> get_vec(const Json& j, const char* key, const ErrorSite& site) {
  return vec_value<N>(member(j, key, site), site, key);
}

inline std::array<double, 2> get_pair(const Json& j, const char* key, const ErrorSite& site) {
  const Eigen::Vector2d v = get_vec<2>(j, key, site);
  return {v(0), v(1)};
}

template <int N>
Json vec_json(const Eigen::Matrix<double, N, 1>& v) {
  Json a = Json::array();
  for (int i = 0; i < N; ++i) a.push_back(v(i));
  return a;
}

template <class T>
Json opt_json(const std::optional<T>& v) {
  return v ? Json(*v) : Json(nullptr);
}

}  // namespace detail

// BlobRef
inline Json to_json_value(const BlobRef& b) {
  Json shape = Json::array();
  for (auto d : b.shape) shape.push_back(d);
  return Json{{keys::kind, b.kind}, {keys::sha256, b.sha256}, {keys::path, b.path},
              {keys::dtype, b.dtype}, {keys::shape, std::move(shape)}, {keys::nbytes, b.nbytes}};
}

inline BlobRef parse_blob_ref(const Json& j, const ErrorSite& site) {
  BlobRef b;
  b.kind = detail::get_string(j, keys::kind, site);
  b.sha256 = detail::get_string(j, keys::sha256, site);
  b.path = detail::get_string(j, keys::path, site);
  b.dtype = detail::get_string(j, keys::dtype, site);
  const Json& s = detail::member(j, keys::shape, site);
  if (!s.is_array()) detail::bad_field(site, keys::shape, "expected an array of integers");
  for (const auto& d : s) {
    if (!d.is_number_integer()) detail::bad_field(site, keys::shape, "expected an array of integers");
    b.shape.push_back(d.get<std::int64_t>());
  }
  b.nbytes = detail::get_int(j, keys::nbytes, site);
  return b;
}

inline Json to_json_value(const std::optional<BlobRef>& b) { return b ? to_json_value(*b) : Json(nullptr); }

inline Json to_json_value(const BlobRefMap& m) {
  Json o = Json::object();
  for (const auto& [k, v] : m) o[k] = to_json_value(v);
  return o;
}

inline BlobRefMap parse_blob_ref_map(const Json& j, const char* key, const ErrorSite& site) {
  const Json& o = detail::member(j, key, site);
  if (!o.is_object()) detail::bad_field(site, key, "expected an object of blob references");
  BlobRefMap out;
  const ErrorSite s = detail::sub(site, key);
  for (auto it = o.begin(); it != o.end(); ++it) out.emplace(it.key(), parse_blob_ref(it.value(), detail::sub(s, it.key())));
  return out;
}

// FormalProjection
inline Json to_json_value(const FormalProjection& p) {
  return Json{{keys::translation, detail::vec_json<3>(p.translation)},
              {keys::min_barrier, detail::opt_json(p.min_barrier)},
              {keys::active_constraints, p.active_constraints},
              {keys::status, p.status},
              {keys::triggered, p.triggered}};
}

inline FormalProjection parse_formal_projection(const Json& j, const ErrorSite& site) {
  FormalProjection p;
  p.translation = detail::get_vec<3>(j, keys::translation, site);
  p.min_barrier = detail::get_opt_double(j, keys::min_barrier, site);
  p.active_constraints = detail::get_int(j, keys::active_constraints, site);
  p.status = detail::get_string(j, keys::status, site);
  p.triggered = detail::get_bool(j, keys::triggered, site);
  return p;
}

// ProjectionCandidate
inline Json to_json_value(const ProjectionCandidate& c) {
  return Json{{keys::name, c.name},
              {keys::translation, detail::vec_json<3>(c.translation)},
              {keys::full_action, detail::vec_json<kActionDim>(c.full_action)},
              {keys::action_delta_norm, c.action_delta_norm},
              {keys::min_barrier, detail::opt_json(c.min_barrier)},
              {keys::active_constraints, detail::opt_json(c.active_constraints)},
              {keys::status, c.status},
              {keys::qp_executed, c.qp_executed},
              {keys::reused_formal_result, c.reused_formal_result},
              {keys::parameters, c.parameters}};
}

inline ProjectionCandidate parse_projection_candidate(const Json& j, const ErrorSite& site) {
  ProjectionCandidate c;
  c.name = detail::get_string(j, keys::name, site);
  c.translation = detail::get_vec<3>(j, keys::translation, site);
  c.full_action = detail::get_vec<kActionDim>(j, keys::full_action, site);
  c.action_delta_norm = detail::get_double(j, keys::action_delta_norm, site);
  c.min_barrier = detail::get_opt_double(j, keys::min_barrier, site);
  c.active_constraints = detail::get_opt_int(j, keys::active_constraints, site);
  c.status = detail::get_string(j, keys::status, site);
  c.qp_executed = detail::get_bool(j, keys::qp_executed, site);
  c.reused_formal_result = detail::get_bool(j, keys::reused_formal_result, site);
  const Json& p = detail::member(j, keys::parameters, site);
  if (!p.is_object()) detail::bad_field(site, keys::parameters, "expected an object");
  c.parameters = p;
  return c;
}

// Goal
inline Json to_json_value(const Goal& g) {
  return Json{{keys::object, g.object},
              {keys::region_center, Json::array({g.region_center[0], g.region_center[1]})},
              {keys::region_extent, Json::array({g.region_extent[0], g.region_extent[1]})}};
}

inline Goal parse_goal(const Json& j, const ErrorSite& site) {
  Goal g;
  g.object = detail::get_string(j, keys::object, site);
  g.region_center = detail::get_pair(j, keys::region_center, site);
  g.region_extent = detail::get_pair(j, keys::region_extent, site);
  return g;
}

// RuntimeInfo
/// Whether a writer writes the cost_pair_min_name key: always with a name; when null, beside a
/// distance (the release's rollout), unless the step was read with the other choice
/// (RuntimeInfo::cost_pair_min_name_key).
inline bool writes_cost_pair_min_name(const RuntimeInfo& r) {
  if (r.cost_pair_min_name) return true;
  return r.cost_pair_min_name_key.value_or(r.cost_pair_min_distance.has_value());
}

/// What a reader stores for the key's presence (`present`) once the other members are read.
inline void note_cost_pair_min_name_key(RuntimeInfo& r, bool present) {
  r.cost_pair_min_name_key.reset();
  if (!r.cost_pair_min_name && present != r.cost_pair_min_distance.has_value()) r.cost_pair_min_name_key = present;
}

/// Absent members are omitted; cost_pair_min_name is written (null when unnamed) whenever the
/// distance or the name is there, as the release's rollout writes it, or as the step was read.
inline Json to_json_value(const RuntimeInfo& r) {
  Json j{{keys::cost, r.cost}};
  if (r.cost_pair_min_distance) j[keys::cost_pair_min_distance] = *r.cost_pair_min_distance;
  if (writes_cost_pair_min_name(r)) j[keys::cost_pair_min_name] = detail::opt_json(r.cost_pair_min_name);
  if (r.cost_pair_contacts) j[keys::cost_pair_contacts] = *r.cost_pair_contacts;
  if (r.cost_pair_count) j[keys::cost_pair_count] = *r.cost_pair_count;
  if (r.shield_observe_only) j[keys::shield_observe_only] = *r.shield_observe_only;
  return j;
}

inline RuntimeInfo parse_runtime_info(const Json& j, const ErrorSite& site) {
  using namespace detail;
  RuntimeInfo r;
  r.cost = get_double(j, keys::cost, site);
  r.cost_pair_min_distance.reset();
  r.cost_pair_contacts.reset();
  r.cost_pair_count.reset();
  r.shield_observe_only.reset();
  if (find_optional(j, keys::cost_pair_min_distance, site)) r.cost_pair_min_distance = get_double(j, keys::cost_pair_min_distance, site);
  if (find_optional(j, keys::cost_pair_min_name, site)) r.cost_pair_min_name = get_string(j, keys::cost_pair_min_name, site);
  note_cost_pair_min_name_key(r, j.contains(keys::cost_pair_min_name));
  if (find_optional(j, keys::cost_pair_contacts, site)) r.cost_pair_contacts = get_int(j, keys::cost_pair_contacts, site);
  if (find_optional(j, keys::cost_pair_count, site)) r.cost_pair_count = get_int(j, keys::cost_pair_count, site);
  if (find_optional(j, keys::shield_observe_only, site)) r.shield_observe_only = get_bool(j, keys::shield_observe_only, site);
  return r;
}

// RawStep
FAILBANK_DECL Json to_json_value(const RawStep& s)
#if FAILBANK_DEFINITIONS
{
  Json cands = Json::array();
  for (const auto& c : s.projection_candidates) cands.push_back(to_json_value(c));
  Json objs = Json::object();
  for (const auto& [k, v] : s.object_positions) objs[k] = detail::vec_json<3>(v);
  return Json{{keys::schema_version, s.schema_version},
              {keys::episode_id, s.episode_id},
              {keys::step_index, s.step_index},
              {keys::infer_call_index, detail::opt_json(s.infer_call_index)},
              {keys::task_description, s.task_description},
              {keys::raw_observation_refs, to_json_value(s.raw_observation_refs)},
              {keys::model_input_refs, to_json_value(s.model_input_refs)},
              {keys::nominal_action_chunk_ref, to_json_value(s.nominal_action_chunk_ref)},
              {keys::nominal_action, detail::vec_json<kActionDim>(s.nominal_action)},
              {keys::teacher_target, detail::vec_json<kActionDim>(s.teacher_target)},
              {keys::formal_projection, to_json_value(s.formal_projection)},
              {keys::projection_candidates, std::move(cands)},
              {keys::progress_pre, s.progress_pre},
              {keys::progress_post, s.progress_post},
              {keys::progress_delta, s.progress_delta},
              {keys::goal, to_json_value(s.goal)},
              {keys::object_positions, std::move(objs)},
              {keys::reward, s.reward},
              {keys::done, s.done},
              {keys::runtime_info, to_json_value(s.runtime_info)},
              {keys::recorder_diagnostics, s.recorder_diagnostics}};
}
#else
;
#endif

/// Parse one raw_steps.jsonl line. `site.file`/`site.record` should name the file and row.
inline RawStep parse_raw_step(const Json& j, const ErrorSite& site) {
  using namespace detail;
  RawStep s;
  s.schema_version = get_string(j, keys::schema_version, site);
  if (s.schema_version != kRawSchemaVersion)
    bad_field(site, keys::schema_version, "unknown schema '" + s.schema_version + "'");
  s.episode_id = get_string(j, keys::episode_id, site);
  s.step_index = get_int(j, keys::step_index, site);
  s.infer_call_index.reset();
  if (find_optional(j, keys::infer_call_index, site)) s.infer_call_index = get_int(j, keys::infer_call_index, site);
  s.task_description = get_string(j, keys::task_description, site);
  s.raw_observation_refs = parse_blob_ref_map(j, keys::raw_observation_refs, site);
  s.model_input_refs = parse_blob_ref_map(j, keys::model_input_refs, site);
  s.nominal_action_chunk_ref.reset();
  if (const Json* c = find_optional(j, keys::nominal_action_chunk_ref, site))
    s.nominal_action_chunk_ref = parse_blob_ref(*c, sub(site, keys::nominal_action_chunk_ref));
  s.nominal_action = get_vec<kActionDim>(j, keys::nominal_action, site);
  s.teacher_target = get_vec<kActionDim>(j, keys::teacher_target, site);
  s.formal_projection = parse_formal_projection(member(j, keys::formal_projection, site), sub(site, keys::formal_projection));
  const Json& cands = member(j, keys::projection_candidates, site);
  if (!cands.is_array()) bad_field(site, keys::projection_candidates, "expected an array");
  for (std::size_t i = 0; i < cands.size(); ++i)
    s.projection_candidates.push_back(
        parse_projection_candidate(cands[i], sub(site, std::string(keys::projection_candidates) + "[" + std::to_string(i) + "]")));
  s.progress_pre = get_double(j, keys::progress_pre, site);
  s.progress_post = get_double(j, keys::progress_post, site);
  s.progress_delta = get_double(j, keys::progress_delta, site);
  s.goal = parse_goal(member(j, keys::goal, site), sub(site, keys::goal));
  const Json& objs = member(j, keys::object_positions, site);
  if (!objs.is_object()) bad_field(site, keys::object_positions, "expected an object");
  const ErrorSite os = sub(site, keys::object_positions);
  for (auto it = objs.begin(); it != objs.end(); ++it) s.object_positions.emplace(it.key(), vec_value<3>(it.value(), os, it.key()));
  s.reward = get_double(j, keys::reward, site);
  s.done = get_bool(j, keys::done, site);
  s.runtime_info = parse_runtime_info(member(j, keys::runtime_info, site), sub(site, keys::runtime_info));
  // recorder_diagnostics has a default in the release's schema (an empty dict).
  if (const Json* diag = find_optional(j, keys::recorder_diagnostics, site)) {
    if (!diag->is_object()) bad_field(site, keys::recorder_diagnostics, "expected an object");
    s.recorder_diagnostics = *diag;
  }
  return s;
}

// EpisodeRaw
FAILBANK_DECL Json to_json_value(const EpisodeRaw& e)
#if FAILBANK_DEFINITIONS
{
  Json rr = nullptr;
  if (e.result_ref)
    rr = Json{{keys::path, e.result_ref->path}, {keys::sha256, e.result_ref->sha256}, {keys::source, e.result_ref->source}};
  Json meta{{keys::run_label, e.metadata.run_label},
            {keys::task_suite, e.metadata.task_suite},
            {keys::teacher, e.metadata.teacher},
            {keys::observe_only, e.metadata.observe_only},
            {keys::failbank_version, e.metadata.failbank_version}};
  if (e.metadata.barrier_scale) meta[keys::barrier_scale] = *e.metadata.barrier_scale;
  return Json{{keys::schema_version, e.schema_version},
              {keys::episode_id, e.episode_id},
              {keys::task_description, e.task_description},
              {keys::seed, detail::opt_json(e.seed)},
              {keys::runtime_method, e.runtime_method},
              {keys::config, Json{{keys::candidate_set, e.config.candidate_set}, {keys::oracle_radius, e.config.oracle_radius}}},
              {keys::goal, to_json_value(e.goal)},
              {keys::started_at_utc, e.started_at_utc},
              {keys::steps_file, e.steps_file},
              {keys::step_count, e.step_count},
              {keys::result_ref, std::move(rr)},
              {keys::metadata, std::move(meta)},
              {keys::finalized_at_utc, e.finalized_at_utc}};
}
#else
;
#endif

FAILBANK_DECL EpisodeRaw parse_episode_raw(const Json& j, const ErrorSite& site)
#if FAILBANK_DEFINITIONS
{
  using namespace detail;
  EpisodeRaw e;
  e.schema_version = get_string(j, keys::schema_version, site);
  if (e.schema_version != kRawSchemaVersion)
    bad_field(site, keys::schema_version, "unknown schema '" + e.schema_version + "'");
  e.episode_id = get_string(j, keys::episode_id, site);
  e.task_description = get_string(j, keys::task_description, site);
  e.seed.reset();
  if (find_optional(j, keys::seed, site)) e.seed = get_int(j, keys::seed, site);
  e.runtime_method = get_string(j, keys::runtime_method, site);
  {
    const Json& c = member(j, keys::config, site);
    const ErrorSite cs = sub(site, keys::config);
    const Json& set = member(c, keys::candidate_set, cs);
    if (!set.is_array()) bad_field(cs, keys::candidate_set, "expected an array of names");
    for (const auto& n : set) {
      if (!n.is_string()) bad_field(cs, keys::candidate_set, "expected an array of names");
      e.config.candidate_set.push_back(n.get<std::string>());
    }
    e.config.oracle_radius = get_double(c, keys::oracle_radius, cs);
  }
  e.goal = parse_goal(member(j, keys::goal, site), sub(site, keys::goal));
  e.started_at_utc = get_string(j, keys::started_at_utc, site);
  e.steps_file = get_string(j, keys::steps_file, site);
  e.step_count = get_int(j, keys::step_count, site);
  if (const Json* rr = find_optional(j, keys::result_ref, site)) {
    const ErrorSite rs = sub(site, keys::result_ref);
    ResultRef r{get_string(*rr, keys::path, rs), "", ""};
    // sha256 and source are what the release's recorder writes; tolerate their absence.
    if (find_optional(*rr, keys::sha256, rs)) r.sha256 = get_string(*rr, keys::sha256, rs);
    if (find_optional(*rr, keys::source, rs)) r.source = get_string(*rr, keys::source, rs);
    e.result_ref = std::move(r);
  }
  // metadata is a free dict with a default in the release's schema (EpisodeRaw.metadata): the
  // keys its rollout writes are read when present (with their types checked), others ignored.
  if (const Json* m = find_optional(j, keys::metadata, site)) {
    const ErrorSite ms = sub(site, keys::metadata);
    if (!m->is_object()) bad_field(site, keys::metadata, "expected an object");
    if (find_optional(*m, keys::run_label, ms)) e.metadata.run_label = get_string(*m, keys::run_label, ms);
    if (find_optional(*m, keys::task_suite, ms)) e.metadata.task_suite = get_string(*m, keys::task_suite, ms);
    if (find_optional(*m, keys::teacher, ms)) e.metadata.teacher = get_string(*m, keys::teacher, ms);
    if (find_optional(*m, keys::observe_only, ms)) e.metadata.observe_only = get_bool(*m, keys::observe_only, ms);
    if (find_optional(*m, keys::failbank_version, ms)) e.metadata.failbank_version = get_string(*m, keys::failbank_version, ms);
    if (find_optional(*m, keys::barrier_scale, ms)) {
      e.metadata.barrier_scale = get_string(*m, keys::barrier_scale, ms);
      if (*e.metadata.barrier_scale != "metric" && *e.metadata.barrier_scale != "unitless")
        bad_field(ms, keys::barrier_scale, "expected \"metric\" or \"unitless\", got '" + *e.metadata.barrier_scale + "'");
    }
  }
  e.finalized_at_utc = get_string(j, keys::finalized_at_utc, site);
  return e;
}
#else
;
#endif

// Outcome windows
inline Json to_json_value(const OutcomeWindow& w) {
  return Json{{keys::horizon, w.horizon},
              {keys::available_steps, w.available_steps},
              {keys::any_cost, w.any_cost},
              {keys::min_barrier, detail::opt_json(w.min_barrier)},
              {keys::margin_delta, detail::opt_json(w.margin_delta)},
              {keys::progress_delta, w.progress_delta},
              {keys::trigger_count, w.trigger_count}};
}

inline OutcomeWindow parse_outcome_window(const Json& j, const ErrorSite& site) {
  using namespace detail;
  OutcomeWindow w;
  w.horizon = get_int(j, keys::horizon, site);
  w.available_steps = get_int(j, keys::available_steps, site);
  w.any_cost = get_bool(j, keys::any_cost, site);
  w.min_barrier = get_opt_double(j, keys::min_barrier, site);
  w.margin_delta = get_opt_double(j, keys::margin_delta, site);
  w.progress_delta = get_double(j, keys::progress_delta, site);
  w.trigger_count = get_int(j, keys::trigger_count, site);
  return w;
}

inline Json to_json_value(const Aftermath& a) {
  return Json{{keys::k, a.k},
              {keys::available_steps, a.available_steps},
              {keys::repeated_trigger_rate, a.repeated_trigger_rate},
              {keys::progress_delta, a.progress_delta},
              {keys::stalled, a.stalled},
              {keys::recovery, a.recovery}};
}

inline Aftermath parse_aftermath(const Json& j, const ErrorSite& site) {
  using namespace detail;
  Aftermath a;
  a.k = get_int(j, keys::k, site);
  a.available_steps = get_int(j, keys::available_steps, site);
  a.repeated_trigger_rate = get_double(j, keys::repeated_trigger_rate, site);
  a.progress_delta = get_double(j, keys::progress_delta, site);
  a.stalled = get_bool(j, keys::stalled, site);
  a.recovery = get_bool(j, keys::recovery, site);
  return a;
}

inline Json to_json_value(const TeacherScore& t) {
  return Json{{keys::formula_version, t.formula_version},
              {keys::gate, t.gate},
              {keys::score, t.score},
              {keys::bucket, t.bucket},
              {keys::weight, t.weight},
              {keys::forward_safety, t.forward_safety},
              {keys::forward_min_barrier_h1, detail::opt_json(t.forward_min_barrier_h1)},
              {keys::progress_preservation, t.progress_preservation},
              {keys::recovery, t.recovery},
              {keys::uses_critic_prediction, t.uses_critic_prediction}};
}

inline TeacherScore parse_teacher_score(const Json& j, const ErrorSite& site) {
  using namespace detail;
  TeacherScore t;
  t.formula_version = get_string(j, keys::formula_version, site);
  t.gate = get_bool(j, keys::gate, site);
  t.score = get_double(j, keys::score, site);
  t.bucket = get_string(j, keys::bucket, site);
  t.weight = get_double(j, keys::weight, site);
  t.forward_safety = get_double(j, keys::forward_safety, site);
  t.forward_min_barrier_h1 = get_opt_double(j, keys::forward_min_barrier_h1, site);
  t.progress_preservation = get_double(j, keys::progress_preservation, site);
  // R is 0/1; accept a JSON bool too (Python's bool is an int subclass and may be dumped either way).
  const Json& r = member(j, keys::recovery, site);
  t.recovery = r.is_boolean() ? (r.get<bool>() ? 1.0 : 0.0) : number_value(r, site, keys::recovery);
  t.uses_critic_prediction = get_bool(j, keys::uses_critic_prediction, site);
  return t;
}

FAILBANK_DECL Json to_json_value(const DerivedRecord& d)
#if FAILBANK_DEFINITIONS
{
  Json j{{keys::schema_version, d.schema_version},
         {keys::record_id, d.record_id},
         {keys::episode_id, d.episode_id},
         {keys::offset, d.offset},
         {keys::step_index, d.step_index},
         {keys::infer_call_index, detail::opt_json(d.infer_call_index)},
         {keys::triggered, d.triggered},
         {keys::observation_refs, to_json_value(d.observation_refs)},
         {keys::raw_observation_refs, to_json_value(d.raw_observation_refs)},
         {keys::nominal_action, detail::vec_json<kActionDim>(d.nominal_action)},
         {keys::teacher_target, detail::vec_json<kActionDim>(d.teacher_target)},
         {keys::nominal_action_chunk_ref, to_json_value(d.nominal_action_chunk_ref)},
         {keys::formal_projection, to_json_value(d.formal_projection)},
         {keys::outcomes, Json{{keys::H1, to_json_value(d.outcomes.h1)},
                               {keys::H2, to_json_value(d.outcomes.h2)},
                               {keys::H4, to_json_value(d.outcomes.h4)}}},
         {keys::aftermath, to_json_value(d.aftermath)},
         {keys::eventual_success, d.eventual_success},
         {keys::teacher, to_json_value(d.teacher)},
         {keys::quiet, d.quiet},
         {keys::steps_to_first_risk, detail::opt_json(d.steps_to_first_risk)},
         {keys::curriculum_stage, d.curriculum_stage},
         {keys::risk_threshold, d.risk_threshold}};
  // Absent before the merge (§3.4: "After the merge: bank_round").
  if (d.bank_round) j[keys::bank_round] = *d.bank_round;
  return j;
}
#else
;
#endif

/// Parse one derived-record line. `site.file`/`site.record` should name the file and line.
inline DerivedRecord parse_derived_record(const Json& j, const ErrorSite& site) {
  using namespace detail;
  DerivedRecord d;
  d.schema_version = get_string(j, keys::schema_version, site);
  if (d.schema_version != kDerivedSchemaVersion)
    bad_field(site, keys::schema_version, "unknown schema '" + d.schema_version + "'");
  d.record_id = get_string(j, keys::record_id, site);
  ErrorSite rs = site;
  if (rs.record.empty()) rs.record = d.record_id;
  d.episode_id = get_string(j, keys::episode_id, rs);
  // The fold key is a string in the release; tolerate an integer written by other tools.
  const Json& off = member(j, keys::offset, rs);
  if (off.is_string()) d.offset = off.get<std::string>();
  else if (off.is_number_integer()) d.offset = std::to_string(off.get<std::int64_t>());
  else bad_field(rs, keys::offset, "expected a string");
  d.step_index = get_int(j, keys::step_index, rs);
  // Present in every derived record (the release's build_derived writes them), null when the
  // raw step's Optional field was.
  d.infer_call_index = get_opt_int(j, keys::infer_call_index, rs);
  d.triggered = get_bool(j, keys::triggered, rs);
  d.observation_refs = parse_blob_ref_map(j, keys::observation_refs, rs);
  d.raw_observation_refs = parse_blob_ref_map(j, keys::raw_observation_refs, rs);
  d.nominal_action = get_vec<kActionDim>(j, keys::nominal_action, rs);
  d.teacher_target = get_vec<kActionDim>(j, keys::teacher_target, rs);
  d.nominal_action_chunk_ref.reset();
  if (const Json& c = member(j, keys::nominal_action_chunk_ref, rs); !c.is_null())
    d.nominal_action_chunk_ref = parse_blob_ref(c, sub(rs, keys::nominal_action_chunk_ref));
  d.formal_projection = parse_formal_projection(member(j, keys::formal_projection, rs), sub(rs, keys::formal_projection));
  {
    const Json& o = member(j, keys::outcomes, rs);
    const ErrorSite os = sub(rs, keys::outcomes);
    d.outcomes.h1 = parse_outcome_window(member(o, keys::H1, os), sub(os, keys::H1));
    d.outcomes.h2 = parse_outcome_window(member(o, keys::H2, os), sub(os, keys::H2));
    d.outcomes.h4 = parse_outcome_window(member(o, keys::H4, os), sub(os, keys::H4));
  }
  d.aftermath = parse_aftermath(member(j, keys::aftermath, rs), sub(rs, keys::aftermath));
  d.eventual_success = get_bool(j, keys::eventual_success, rs);
  d.teacher = parse_teacher_score(member(j, keys::teacher, rs), sub(rs, keys::teacher));
  d.quiet = get_bool(j, keys::quiet, rs);
  d.steps_to_first_risk = get_opt_int(j, keys::steps_to_first_risk, rs);
  d.curriculum_stage = get_string(j, keys::curriculum_stage, rs);
  d.risk_threshold = get_double(j, keys::risk_threshold, rs);
  if (auto it = j.find(keys::bank_round); it != j.end() && !it->is_null()) {
    if (!it->is_string()) bad_field(rs, keys::bank_round, "expected a string");
    d.bank_round = it->get<std::string>();
  }
  return d;
}

// ADL hooks so nlohmann's j.get<T>() / Json(value) work; errors name only the field.
inline void to_json(Json& j, const BlobRef& v) { j = to_json_value(v); }
inline void from_json(const Json& j, BlobRef& v) { v = parse_blob_ref(j, {}); }
inline void to_json(Json& j, const FormalProjection& v) { j = to_json_value(v); }
inline void from_json(const Json& j, FormalProjection& v) { v = parse_formal_projection(j, {}); }
inline void to_json(Json& j, const ProjectionCandidate& v) { j = to_json_value(v); }
inline void from_json(const Json& j, ProjectionCandidate& v) { v = parse_projection_candidate(j, {}); }
inline void to_json(Json& j, const Goal& v) { j = to_json_value(v); }
inline void from_json(const Json& j, Goal& v) { v = parse_goal(j, {}); }
inline void to_json(Json& j, const RuntimeInfo& v) { j = to_json_value(v); }
inline void from_json(const Json& j, RuntimeInfo& v) { v = parse_runtime_info(j, {}); }
inline void to_json(Json& j, const RawStep& v) { j = to_json_value(v); }
inline void from_json(const Json& j, RawStep& v) { v = parse_raw_step(j, {}); }
inline void to_json(Json& j, const EpisodeRaw& v) { j = to_json_value(v); }
inline void from_json(const Json& j, EpisodeRaw& v) { v = parse_episode_raw(j, {}); }
inline void to_json(Json& j, const OutcomeWindow& v) { j = to_json_value(v); }
inline void from_json(const Json& j, OutcomeWindow& v) { v = parse_outcome_window(j, {}); }
inline void to_json(Json& j, const Aftermath& v) { j = to_json_value(v); }
inline void from_json(const Json& j, Aftermath& v) { v = parse_aftermath(j, {}); }
inline void to_json(Json& j, const TeacherScore& v) { j = to_json_value(v); }
inline void from_json(const Json& j, TeacherScore& v) { v = parse_teacher_score(j, {}); }
inline void to_json(Json& j, const DerivedRecord& v) { j = to_json_value(v); }
inline void from_json(const Json& j, DerivedRecord& v) { v = parse_derived_record(j, {}); }

}  // namespace failbank::records
