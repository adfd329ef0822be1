// One derived-record line (derived/folds/<fold>/{train,validation}.jsonl) through
// admit::parse_derived_record_line: failbank::format_error is the only refusal, and an accepted
// record written back by admit::derived_json reads back equal.
#include "failbank/admit/derived_json.hpp"
#include "failbank/admit/derived_parse.hpp"
#include "fuzz_common.hpp"

using namespace failbank;

extern "C" int LLVMFuzzerTestOneInput(const unsigned char* data, std::size_t size) {
  const std::string_view line = fuzz::as_text(data, size);
  const ErrorSite site{"fuzz/train.jsonl", "line 1", ""};
  records::DerivedRecord d;
  if (!fuzz::refuses_only_with_failbank_errors([&] { d = admit::parse_derived_record_line(line, site); })) return 0;
  const std::string written = admit::derived_json(d);
  records::DerivedRecord back;
  FUZZ_REQUIRE(fuzz::refuses_only_with_failbank_errors([&] { back = admit::parse_derived_record_line(written, site); }));
  FUZZ_REQUIRE(back == d);
  return 0;
}
