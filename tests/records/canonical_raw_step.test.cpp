// The canonical fast path for raw_steps.jsonl lines must give exactly what the general parser
// gives, take the fast path on every line our writer produces, and hand everything else to the
// general parser (which stays fail-closed).
#include <catch2/catch.hpp>

#include <charconv>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/records/canonical_raw_step.hpp"
#include "failbank/records/raw_step_json.hpp"
#include "failbank/records/synthetic.hpp"
#include "test_support.hpp"

using namespace failbank::records;

namespace {

std::uint64_t bits(double d) {
  std::uint64_t b = 0;
  std::memcpy(&b, &d, sizeof(b));
  return b;
}

/// Seeded synthetic steps across several episodes and blob pools, with nulls, empty maps and
/// numbers of every magnitude the canonical writer can produce.
std::vector<RawStep> seeded_steps(std::size_t n, std::uint64_t seed) {
  const auto dir = failbank::test::fresh_dir("canon-steps");
  synthetic::StoreSpec spec;
  spec.seed = seed;
  BlobStore blobs(dir / "blobs", BlobStoreOptions{false});
  failbank::Rng rng(seed);
  std::vector<RawStep> out;
  for (std::size_t ep = 0; out.size() < n; ++ep) {
    const auto pool = synthetic::make_blob_pool(blobs, spec, rng);
    const auto hdr = synthetic::make_episode_header(spec, ep);
    for (std::size_t row = 0; row < 100 && out.size() < n; ++row) {
      RawStep s = synthetic::make_step(hdr, pool, row, rng.uniform(0.0, 0.4), rng.uniform01() < 0.4, rng.uniform(-1, 1),
                                       rng.uniform(-1, 1), rng.uniform01() < 0.1 ? 1.0 : 0.0, rng);
      const double scale = std::pow(10.0, rng.uniform(-40.0, 40.0));
      s.reward = rng.uniform(-1, 1) * scale;  // exponent forms 1e-05, 1.5e+22, …
      s.progress_delta = static_cast<double>(rng.uniform_index(100000)) - 50000.0;  // integral values
      if (rng.uniform01() < 0.1) s.runtime_info.cost = -0.0;                         // written 0.0
      if (rng.uniform01() < 0.3) s.formal_projection.min_barrier.reset();
      if (rng.uniform01() < 0.3) s.runtime_info.cost_pair_min_name.reset();
      if (rng.uniform01() < 0.2) s.projection_candidates.resize(rng.uniform_index(3));
      if (rng.uniform01() < 0.1) s.raw_observation_refs.clear();
      if (rng.uniform01() < 0.1) s.object_positions.clear();
      if (rng.uniform01() < 0.1) s.nominal_action_chunk_ref->shape.clear();
      if (rng.uniform01() < 0.2)
        s.recorder_diagnostics = Json{{"a", 1}, {"b", -2}, {"c", 0.5}, {"d", true}, {"e", nullptr}, {"f", "x"}};
      if (rng.uniform01() < 0.1) s.recorder_diagnostics = Json{{"nested", Json::array({1, 2.5, nullptr})}};
      if (!s.projection_candidates.empty() && rng.uniform01() < 0.2)
        s.projection_candidates[0].parameters = Json{{"k", Json{{"deep", 1}}}, {"z", 18446744073709551615ULL}};
      out.push_back(std::move(s));
    }
  }
  std::filesystem::remove_all(dir);
  return out;
}

/// The general parser's answer (nullopt if it refuses the line).
std::optional<RawStep> general(const std::string& line) {
  try {
    return parse_raw_step_line_general(line, {});
  } catch (const failbank::format_error&) {
    return std::nullopt;
  }
}

/// Replace the first occurrence of `from` in `s` (which must be there).
std::string replace_once(std::string s, const std::string& from, const std::string& to) {
  const auto p = s.find(from);
  REQUIRE(p != std::string::npos);
  s.replace(p, from.size(), to);
  return s;
}

}  // namespace

TEST_CASE("canonical fast path equals the general parser on seeded synthetic steps", "[records][rawjson][canonical]") {
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    const auto steps = seeded_steps(1500, seed);
    for (const auto& s : steps) {
      const std::string line = raw_step_json(s);
      RawStep fast;
      REQUIRE(try_parse_canonical_raw_step(line, fast));  // every line we write takes the fast path
      const RawStep slow = parse_raw_step_line_general(line, {});
      REQUIRE(fast == slow);
      REQUIRE(fast == s);
      // Beyond operator== (where -0.0 == 0.0): the same bits in every double of the step.
      REQUIRE(bits(fast.reward) == bits(slow.reward));
      REQUIRE(bits(fast.runtime_info.cost) == bits(slow.runtime_info.cost));
      for (int k = 0; k < failbank::kActionDim; ++k) REQUIRE(bits(fast.nominal_action(k)) == bits(slow.nominal_action(k)));
      // Number types of the free-form members as nlohmann's parser makes them.
      REQUIRE(fast.recorder_diagnostics.dump() == slow.recorder_diagnostics.dump());
      for (std::size_t c = 0; c < fast.projection_candidates.size(); ++c)
        REQUIRE(fast.projection_candidates[c].parameters.dump() == slow.projection_candidates[c].parameters.dump());
    }
  }
}

TEST_CASE("canonical fast path reuses a parse target without leaking old values", "[records][rawjson][canonical]") {
  const auto steps = seeded_steps(300, 11);
  RawStep target;
  for (const auto& s : steps) {
    REQUIRE(try_parse_canonical_raw_step(raw_step_json(s), target));
    REQUIRE(target == s);
  }
}

TEST_CASE("decimal to double conversion is bit identical to from_chars", "[records][rawjson][canonical]") {
  failbank::Rng rng(2024);
  auto check = [](const std::string& text) {
    double want = 0.0;
    const auto r = std::from_chars(text.data(), text.data() + text.size(), want);
    const char* p = text.data();
    double got = 0.0;
    if (detail::decimal_to_double(p, text.data() + text.size(), got)) {
      INFO(text);
      REQUIRE(r.ec == std::errc());
      REQUIRE(p == text.data() + text.size());
      REQUIRE(bits(got) == bits(want));
      return true;
    }
    return false;
  };
  std::size_t fast = 0, total = 0;
  char buf[64];
  for (int i = 0; i < 200000; ++i) {
    // Shortest round-trip text of random doubles of many magnitudes (what the writer emits).
    const double d = rng.uniform(-1, 1) * std::pow(10.0, rng.uniform(-30.0, 30.0));
    const auto r = std::to_chars(buf, buf + sizeof(buf), d);
    fast += check(std::string(buf, r.ptr));
    ++total;
  }
  for (int i = 0; i < 200000; ++i) {
    // Random digit strings: 1-21 digits, a decimal point anywhere, optional exponent (the
    // midpoint guard and the 19-digit limit are exercised here).
    std::string t = rng.uniform01() < 0.5 ? "-" : "";
    const auto n = 1 + rng.uniform_index(21);
    const auto dot = rng.uniform_index(n + 1);
    std::string digits;
    for (std::uint64_t k = 0; k < n; ++k) digits += static_cast<char>('0' + rng.uniform_index(10));
    if (digits.size() > 1 && digits[0] == '0') digits[0] = '1';
    if (dot == 0 || dot >= n) t += digits;
    else {
      t += digits.substr(0, dot);
      t += '.';
      t += digits.substr(dot);
    }
    if (rng.uniform01() < 0.5) {
      t += 'e';  // appends, not operator+: GCC 12 -Wrestrict false positive
      t += std::to_string(static_cast<int>(rng.uniform_index(61)) - 30);
    }
    fast += check(t);
    ++total;
  }
  // Exact halfway cases between doubles, and neighbours: 2^53 + 1 is halfway between 2^53 and
  // 2^53 + 2 (ties to even), 0.1 / 0.2 / 0.3, the largest 19-digit numbers.
  for (const char* t : {"9007199254740993", "9007199254740995", "9007199254740993.0000000001e0", "0.1", "0.2", "0.3",
                        "0.30000000000000004", "-0.0", "0", "-0", "1e-27", "1e27", "9223372036854775807",
                        "9223372036854775808", "4503599627370496.5", "4503599627370497.5", "2.2250738585072014e-308",
                        "1.7976931348623157e+308", "5e-324", "123456789012345678e-17"})
    check(t);
  // The fast conversion handles most numbers, from_chars the rest (all of them where long double
  // is not the x87 extended format, or under valgrind, which computes x87 in double precision).
  if (detail::fast_decimal_available()) CHECK(fast > total / 2);
  else CHECK(fast == 0);
}

TEST_CASE("canonical fast path declines edited lines and the general parser decides", "[records][rawjson][canonical]") {
  const auto steps = seeded_steps(4, 21);
  RawStep s = steps[0];
  s.formal_projection.min_barrier = 0.25;
  s.runtime_info.cost_pair_min_name = std::string("mango_1:box_1");
  s.object_positions = {{"a_pos", failbank::Vec3(1.0, 2.0, 3.0)}, {"b_pos", failbank::Vec3(0.5, 0.25, 0.0)}};
  const std::string line = raw_step_json(s);
  RawStep out;
  REQUIRE(try_parse_canonical_raw_step(line, out));

  struct Edit {
    const char* what;
    std::string line;
    bool general_accepts;
  };
  const std::vector<Edit> edits = {
      {"escaped quote in a string", replace_once(line, "\"task_description\":\"", "\"task_description\":\"say \\\"hi\\\" "), true},
      {"unicode escape", replace_once(line, "\"task_description\":\"", "\"task_description\":\"\\u00e9"), true},
      {"raw UTF-8", replace_once(line, "\"task_description\":\"", "\"task_description\":\"\xC3\xA9"), true},
      {"whitespace after a colon", replace_once(line, "\"reward\":", "\"reward\": "), true},
      {"whitespace at the end", line + " ", true},
      {"unknown key", replace_once(line, "{\"done\":", "{\"aaa\":1,\"done\":"), true},
      {"keys out of order", replace_once(replace_once(line, "{\"done\":false,", "{"), "\"step_index\":", "\"done\":false,\"step_index\":"),
       true},
      {"blob keys out of order", replace_once(line, "\"raw_observation_refs\":{", "\"raw_observation_refs\":{\"zz\":{\"dtype\":\"|u1\",\"kind\":\"npy\",\"nbytes\":1,\"path\":\"p\",\"sha256\":\"s\",\"shape\":[]},"),
       true},
      {"duplicate map key", replace_once(line, "\"object_positions\":{", "\"object_positions\":{\"a_pos\":[9.0,9.0,9.0],"), true},
      {"number out of range", replace_once(line, "\"min_barrier\":0.25", "\"min_barrier\":1e999"), false},
      {"NaN", replace_once(line, "\"min_barrier\":0.25", "\"min_barrier\":NaN"), false},
      {"leading zero", replace_once(line, "\"min_barrier\":0.25", "\"min_barrier\":00.25"), false},
      {"float for an integer", replace_once(line, "\"infer_call_index\":", "\"infer_call_index\":1.5,\"x\":"), false},
      {"unknown schema", replace_once(line, "se_hwm_learning_record/v1", "se_hwm_learning_record/v9"), false},
      {"truncated", line.substr(0, line.size() / 2), false},
      {"trailing garbage", line + "x", false},
      {"missing member", replace_once(line, "\"reward\":", "\"rewards\":"), false},
      {"control character", replace_once(line, "\"task_description\":\"", "\"task_description\":\"\t"), false},
  };
  for (const auto& e : edits) {
    INFO(e.what);
    RawStep fast;
    CHECK_FALSE(try_parse_canonical_raw_step(e.line, fast));
    const auto slow = general(e.line);
    CHECK(slow.has_value() == e.general_accepts);
    if (slow) CHECK(parse_raw_step_line(e.line, {}) == *slow);  // the public entry point falls back
    else CHECK_THROWS_AS(parse_raw_step_line(e.line, {}), failbank::format_error);
  }

  // Values the fast path does take: -0.0 (sign kept, as the general parser), exponents, integers
  // in float fields, and 1E+2-style exponents.
  for (const char* v : {"-0.0", "1e-05", "2.5E+3", "7", "-12", "0.000123", "1.7976931348623157e+308"}) {
    INFO(v);
    const std::string edited = replace_once(line, "\"min_barrier\":0.25", std::string("\"min_barrier\":") + v);
    RawStep fast;
    REQUIRE(try_parse_canonical_raw_step(edited, fast));
    const RawStep slow = parse_raw_step_line_general(edited, {});
    REQUIRE(fast == slow);
    REQUIRE(bits(*fast.formal_projection.min_barrier) == bits(*slow.formal_projection.min_barrier));
  }
}

TEST_CASE("unknown schema through the public parser names the field", "[records][rawjson][canonical]") {
  const auto steps = seeded_steps(1, 31);
  const std::string line = replace_once(raw_step_json(steps[0]), "se_hwm_learning_record/v1", "se_hwm_learning_record/v9");
  const failbank::ErrorSite site{"ep/raw_steps.jsonl", "row 3", ""};
  try {
    (void)parse_raw_step_line(line, site);
    FAIL("no throw");
  } catch (const failbank::format_error& e) {
    const std::string w = e.what();
    CHECK(w.find("ep/raw_steps.jsonl") != std::string::npos);
    CHECK(w.find("row 3") != std::string::npos);
    CHECK(w.find("schema_version") != std::string::npos);
  }
}

TEST_CASE("canonical fast path never accepts a corrupted line the general parser refuses", "[records][rawjson][canonical][fuzz]") {
  const auto steps = seeded_steps(50, 41);
  failbank::Rng rng(4242);
  std::size_t fast_taken = 0;
  for (int trial = 0; trial < 4000; ++trial) {
    std::string line = raw_step_json(steps[rng.uniform_index(steps.size())]);
    const auto flips = 1 + rng.uniform_index(3);
    for (std::uint64_t f = 0; f < flips; ++f) {
      const auto pos = static_cast<std::size_t>(rng.uniform_index(line.size()));
      line[pos] = static_cast<char>(line[pos] ^ static_cast<char>(1 + rng.uniform_index(255)));
    }
    RawStep fast;
    const bool took = try_parse_canonical_raw_step(line, fast);
    const auto slow = general(line);
    INFO("line: " << line);
    if (took) {
      REQUIRE(slow.has_value());
      REQUIRE(fast == *slow);
      ++fast_taken;
    }
    // The public entry point agrees with the general parser either way.
    if (slow) REQUIRE(parse_raw_step_line(line, {}) == *slow);
    else REQUIRE_THROWS_AS(parse_raw_step_line(line, {}), failbank::format_error);
  }
  CHECK(fast_taken > 0);  // flips inside digits or strings keep some lines canonical
}
