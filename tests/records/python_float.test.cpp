// records::detail::repr_verdict (records/python_float.hpp) against formatting: for Python's own
// spelling of seeded doubles and for texts near it (one digit more, one less, the last digit
// moved, 17 significant digits, trailing zeros), wherever it decides, its answer is whether
// write_python_float of the text's correctly rounded value gives the text; and it decides the
// usual derived-line token (so the fast path is taken at all).
#include <catch2/catch.hpp>

#include <bit>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include "failbank/records/python_float.hpp"

namespace frd = failbank::records::detail;

namespace {

std::string python_float_repr(double v) {
  char buf[40];
  return std::string(buf, frd::write_python_float(buf, v));
}

/// The truth the verdict must equal: the text's correctly rounded double, formatted, is the text.
bool python_float_spelled(const std::string& text, double& v) {
  const auto r = std::from_chars(text.data(), text.data() + text.size(), v);
  REQUIRE(r.ec == std::errc());
  REQUIRE(r.ptr == text.data() + text.size());
  return python_float_repr(v) == text;
}

}  // namespace

TEST_CASE("repr_verdict equals formatting wherever it decides", "[records][python_float]") {
  std::mt19937_64 rng(2026);
  std::uniform_real_distribution<double> unit(-1.0, 1.0), expo(-4.0, 1.0);
  std::size_t decided = 0, reprs = 0, reprs_decided = 0, no = 0;
  auto check = [&](const std::string& text) {
    double v = 0.0;
    const bool truth = python_float_spelled(text, v);
    const int got = frd::repr_verdict(text, v);
    INFO("text " << text << " value bits " << std::bit_cast<std::uint64_t>(v));
    if (got >= 0) {
      ++decided;
      REQUIRE((got == 1) == truth);
      if (!truth) ++no;
    }
    if (truth) {
      ++reprs;
      if (got >= 0) ++reprs_decided;
    }
  };
  std::vector<double> values;
  for (int i = 0; i < 100000; ++i) {
    values.push_back(unit(rng));                                       // actions, deltas
    values.push_back(std::copysign(std::pow(10.0, expo(rng)), unit(rng)));  // 1e-4 .. 10, both signs
  }
  // Values with short reprs, the range's ends, powers of two and their neighbours.
  for (double x : {0.5, 0.25, 0.1, 0.85, 0.1087, 1.5, 9.75, 1e-4, 9.999999999999998, 0.0001000000000000001, 0.125,
                   0.0009765625, 2.0, 4.0, 8.0, 0.3, 0.7, 1.1})
    for (double y : {x, std::nextafter(x, 0.0), std::nextafter(x, 20.0), -x}) values.push_back(y);
  for (const double x : values) {
    const std::string r = python_float_repr(x);
    check(r);
    char buf[64];
    // 17 significant digits (often not the shortest), and 16, 15.
    for (int prec : {17, 16, 15}) {
      std::snprintf(buf, sizeof(buf), "%.*g", prec, x);
      const std::string g(buf);
      if (g.find('e') == std::string::npos && g.find('.') != std::string::npos) check(g);
    }
    if (r.find('e') != std::string::npos) continue;
    // The last digit moved by one either way, one digit appended, the last one dropped, a 0
    // appended (never the repr).
    std::string up = r, down = r;
    if (up.back() < '9') {
      ++up.back();
      check(up);
    }
    if (down.back() > '1') {
      --down.back();
      check(down);
    }
    for (char c : {'1', '5', '9', '0'}) check(r + c);
    if (r.size() > 3 && r[r.size() - 2] != '.') check(r.substr(0, r.size() - 1));
  }
  // The usual token is decided, both ways.
  CHECK(reprs_decided * 100 > reprs * 95);
  CHECK(no > 50000);
  CHECK(decided > 500000);
}

TEST_CASE("repr_verdict leaves other shapes to formatting", "[records][python_float]") {
  for (const char* t : {"0.0", "1.0", "-0.0", "10.5", "0.00001234", "1e-05", "1.5e+16", "0.5000", "12345678.5",
                        "0.123456789012345678", ".5", "5."}) {
    INFO(t);
    double v = 0.0;
    std::from_chars(t, t + std::char_traits<char>::length(t), v);
    CHECK(frd::repr_verdict(t, v) == -1);
  }
}
