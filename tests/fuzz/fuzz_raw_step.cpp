// One raw_steps.jsonl line through the three raw-step readers:
//   records::parse_raw_step_line_general  (the fail-closed parser: failbank::format_error only)
//   records::try_parse_canonical_raw_step (the fast path: never throws; whatever it accepts the
//                                           general parser accepts with the same RawStep)
//   records::parse_step_view              (Stage 2a's view: never throws; accepts only lines the
//                                           canonical parser accepts, with the same numbers)
// and the writer: an accepted step written by raw_step_json reads back equal.
#include "failbank/records/canonical_raw_step.hpp"
#include "failbank/records/raw_step_json.hpp"
#include "failbank/records/step_view.hpp"
#include "fuzz_common.hpp"

using namespace failbank;
using namespace failbank::records;

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const std::string_view line = fuzz::as_text(data, size);
  const ErrorSite site{"fuzz/raw_steps.jsonl", "row 0", ""};
  RawStep general;
  const bool general_ok = fuzz::refuses_only_with_failbank_errors([&] { general = parse_raw_step_line_general(line, site); });

  RawStep fast;
  bool fast_ok = false;
  fuzz::refuses_only_with_failbank_errors([&] { fast_ok = try_parse_canonical_raw_step(line, fast); });
  if (fast_ok) {
    FUZZ_REQUIRE(general_ok);
    FUZZ_REQUIRE(fast == general);
  }

  StepView v;
  bool view_ok = false;
  fuzz::refuses_only_with_failbank_errors([&] { view_ok = parse_step_view(line, v); });
  if (view_ok) {
    FUZZ_REQUIRE(fast_ok);
    const StepView w = view_of(fast);
    FUZZ_REQUIRE(v.episode_id == w.episode_id && v.step_index == w.step_index && v.infer_call_index == w.infer_call_index);
    FUZZ_REQUIRE(v.teacher_target == w.teacher_target && v.nominal_action == w.nominal_action);
    FUZZ_REQUIRE(v.triggered == w.triggered && v.min_barrier == w.min_barrier && v.formal_status == w.formal_status);
    FUZZ_REQUIRE(v.progress_delta == w.progress_delta && v.cost == w.cost);
    FUZZ_REQUIRE(v.cost_pair_min_distance == w.cost_pair_min_distance && v.cost_pair_count == w.cost_pair_count);
    FUZZ_REQUIRE(v.has_cost_pair_name == w.has_cost_pair_name && v.formal_correction_norm == w.formal_correction_norm);
  }

  if (general_ok) {
    const std::string written = raw_step_json(general);
    RawStep back;
    FUZZ_REQUIRE(fuzz::refuses_only_with_failbank_errors([&] { back = parse_raw_step_line_general(written, site); }));
    FUZZ_REQUIRE(back == general);
  }
  return 0;
}
