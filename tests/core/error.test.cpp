#include <catch2/catch.hpp>

#include <string>

#include "failbank/core/error.hpp"

TEST_CASE("error messages name the file, record and field", "[core][error]") {
  try {
    throw failbank::format_error({"bank/a.jsonl", "17", "weight"}, "not a number");
  } catch (const failbank::error& e) {
    const std::string m = e.what();
    REQUIRE(m.find("bank/a.jsonl") != std::string::npos);
    REQUIRE(m.find("record 17") != std::string::npos);
    REQUIRE(m.find("field 'weight'") != std::string::npos);
    REQUIRE(m.find("not a number") != std::string::npos);
    REQUIRE(e.site().field == "weight");
  }
  REQUIRE_THROWS_AS(failbank::detail::throw_invalid({}, "x"), failbank::invalid_argument);
}
