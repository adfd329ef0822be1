// Canonical JSON must be byte-identical to Python's json.dumps(sort_keys=True,
// separators=(",", ":"), allow_nan=False) with −0.0 → 0.0; Debian's python3 is the oracle.
#include <catch2/catch.hpp>

#include <bit>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <limits>

#include "failbank/core/rng.hpp"
#include "failbank/records/canonical_json.hpp"
#include "test_support.hpp"

using failbank::records::canonical_json;
using Json = nlohmann::json;

namespace {

// A document and, alongside, a lossless spec of it that Python rebuilds independently:
// floats as 64-bit patterns, strings as code-point lists.
struct Gen {
  failbank::Rng rng{20261214};

  std::u32string random_text() {
    std::u32string s;
    const auto len = rng.uniform_index(8);
    for (std::uint64_t i = 0; i < len; ++i) {
      switch (rng.uniform_index(6)) {
        case 0: s += static_cast<char32_t>(rng.uniform_index(0x20)); break;         // controls
        case 1: s += static_cast<char32_t>(0x20 + rng.uniform_index(0x60)); break;  // ASCII incl. DEL
        case 2: s += static_cast<char32_t>(0x80 + rng.uniform_index(0x780)); break;  // 2-byte UTF-8
        case 3: {
          char32_t c = static_cast<char32_t>(0x800 + rng.uniform_index(0xF800 - 0x800));
          if (c >= 0xD800 && c <= 0xDFFF) c = 0x4E2D;  // no lone surrogates
          s += c;
          break;
        }
        case 4: s += static_cast<char32_t>(0x10000 + rng.uniform_index(0xF0000)); break;  // astral
        default: s += U"\"\\/"[rng.uniform_index(3)];
      }
    }
    return s;
  }

  static std::string utf8(const std::u32string& s) {
    std::string o;
    for (char32_t c : s) {
      const auto u = static_cast<std::uint32_t>(c);
      if (u < 0x80) o += static_cast<char>(u);
      else if (u < 0x800) { o += static_cast<char>(0xC0 | (u >> 6)); o += static_cast<char>(0x80 | (u & 0x3F)); }
      else if (u < 0x10000) {
        o += static_cast<char>(0xE0 | (u >> 12)); o += static_cast<char>(0x80 | ((u >> 6) & 0x3F));
        o += static_cast<char>(0x80 | (u & 0x3F));
      } else {
        o += static_cast<char>(0xF0 | (u >> 18)); o += static_cast<char>(0x80 | ((u >> 12) & 0x3F));
        o += static_cast<char>(0x80 | ((u >> 6) & 0x3F)); o += static_cast<char>(0x80 | (u & 0x3F));
      }
    }
    return o;
  }
  static Json cps(const std::u32string& s) {
    Json a = Json::array();
    for (char32_t c : s) a.push_back(static_cast<std::uint32_t>(c));
    return a;
  }

  double random_double() {
    switch (rng.uniform_index(4)) {
      case 0: {  // any finite bit pattern
        for (;;) {
          const double d = std::bit_cast<double>(rng());
          if (std::isfinite(d)) return d;
        }
      }
      case 1: return rng.uniform(-1.0, 1.0) * std::pow(10.0, static_cast<double>(rng.uniform_index(40)) - 20.0);
      case 2: return static_cast<double>(static_cast<std::int64_t>(rng.uniform_index(2000000)) - 1000000) /
                     std::pow(10.0, static_cast<double>(rng.uniform_index(8)));
      default: return std::ldexp(1.0, static_cast<int>(rng.uniform_index(120)) - 60);
    }
  }

  static Json float_spec(double d) { return Json{{"f", std::bit_cast<std::uint64_t>(d)}}; }

  void value(int depth, Json& doc, Json& spec) {
    const auto kind = depth > 3 ? rng.uniform_index(5) : rng.uniform_index(7);
    switch (kind) {
      case 0: { const double d = random_double(); doc = d; spec = float_spec(d); break; }
      case 1: { const auto i = static_cast<std::int64_t>(rng()); doc = i; spec = Json{{"i", std::to_string(i)}}; break; }
      case 2: { auto s = random_text(); doc = utf8(s); spec = Json{{"s", cps(s)}}; break; }
      case 3: { const bool b = rng.uniform01() < 0.5; doc = b; spec = Json{{"b", b}}; break; }
      case 4: doc = nullptr; spec = Json{{"n", 0}}; break;
      case 5: {
        doc = Json::array(); Json items = Json::array();
        const auto n = rng.uniform_index(5);
        for (std::uint64_t i = 0; i < n; ++i) { Json d, s; value(depth + 1, d, s); doc.push_back(d); items.push_back(s); }
        spec = Json{{"a", items}};
        break;
      }
      default: {
        doc = Json::object(); Json items = Json::array();
        const auto n = rng.uniform_index(5);
        for (std::uint64_t i = 0; i < n; ++i) {
          auto key = random_text();
          const std::string k8 = utf8(key);
          if (doc.contains(k8)) continue;
          Json d, s; value(depth + 1, d, s);
          doc[k8] = d;
          items.push_back(Json::array({cps(key), s}));
        }
        spec = Json{{"o", items}};
      }
    }
  }
};

constexpr const char* kOracle = R"PY(
import json, struct, sys
def build(s):
    if 'f' in s:
        v = struct.unpack('<d', struct.pack('<Q', s['f']))[0]
        return 0.0 if v == 0.0 else v          # the release writes -0.0 as 0.0
    if 'i' in s: return int(s['i'])
    if 's' in s: return ''.join(chr(c) for c in s['s'])
    if 'b' in s: return s['b']
    if 'n' in s: return None
    if 'a' in s: return [build(x) for x in s['a']]
    return {''.join(chr(c) for c in k): build(v) for k, v in s['o']}
d = sys.argv[0].rsplit('/', 1)[0]
specs = [json.loads(l) for l in open(d + '/spec.jsonl')]
with open(d + '/python.txt', 'w', encoding='ascii', newline='') as f:
    for s in specs:
        f.write(json.dumps(build(s), sort_keys=True, separators=(',', ':'), allow_nan=False) + '\n')
print('ok', len(specs))
)PY";

}  // namespace

TEST_CASE("canonical json float repr matches Python on named values", "[records][json]") {
  auto f = [](double d) { return canonical_json(Json(d)); };
  CHECK(f(1e-05) == "1e-05");
  CHECK(f(0.0001) == "0.0001");
  CHECK(f(0.1) == "0.1");
  CHECK(f(100.0) == "100.0");
  CHECK(f(1e16) == "1e+16");
  CHECK(f(1e15) == "1000000000000000.0");
  CHECK(f(-0.0) == "0.0");
  CHECK(f(0.0) == "0.0");
  CHECK(f(1.5e300) == "1.5e+300");
  CHECK(f(5e-324) == "5e-324");
  CHECK(f(0.1087) == "0.1087");
  CHECK(f(-2.5) == "-2.5");
  CHECK(f(123456789.125) == "123456789.125");
  CHECK(canonical_json(Json{{"b", 1}, {"a", Json::array({true, nullptr})}}) == R"({"a":[true,null],"b":1})");
}

TEST_CASE("canonical json refuses NaN and infinity naming the path", "[records][json]") {
  Json j{{"x", Json::array({1.0, std::numeric_limits<double>::quiet_NaN()})}};
  try {
    (void)canonical_json(j);
    FAIL("no throw");
  } catch (const failbank::invalid_argument& e) {
    CHECK(std::string(e.what()).find("$.x[1]") != std::string::npos);
  }
  CHECK_THROWS_AS(canonical_json(Json(std::numeric_limits<double>::infinity())), failbank::invalid_argument);
}

TEST_CASE("canonical json escapes like Python ensure_ascii", "[records][json]") {
  CHECK(canonical_json(Json("a\"b\\c\n\t\x01\x7f")) == "\"a\\\"b\\\\c\\n\\t\\u0001\\u007f\"");
  CHECK(canonical_json(Json("\xC3\xA9")) == "\"\\u00e9\"");                 // é
  CHECK(canonical_json(Json("\xF0\x9F\x98\x80")) == "\"\\ud83d\\ude00\"");  // U+1F600
  CHECK_THROWS_AS(canonical_json(Json(std::string("\xC3"))), failbank::invalid_argument);
}

TEST_CASE("canonical json is byte identical to Python json.dumps on random documents", "[records][json][python]") {
  const auto dir = failbank::test::fresh_dir("canon");
  Gen gen;
  std::vector<std::string> ours;
  {
    std::ofstream spec(dir / "spec.jsonl");
    for (int i = 0; i < 3000; ++i) {
      Json doc, s;
      gen.value(0, doc, s);
      ours.push_back(canonical_json(doc));
      spec << s.dump() << '\n';
    }
  }
  const auto r = failbank::test::run_python(dir, kOracle);
  INFO(r.out);
  REQUIRE(r.exit_code == 0);
  std::ifstream py(dir / "python.txt");
  std::string line;
  std::size_t i = 0, mismatches = 0;
  while (std::getline(py, line)) {
    REQUIRE(i < ours.size());
    if (line != ours[i]) {
      ++mismatches;
      UNSCOPED_INFO("doc " << i << "\n python: " << line << "\n ours:   " << ours[i]);
    }
    ++i;
  }
  CHECK(i == ours.size());
  CHECK(mismatches == 0);
}
