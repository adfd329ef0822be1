// .npy v1.0: byte-identical to numpy 1.24's np.save and readable by np.load(allow_pickle=False);
// Debian's python3-numpy is the oracle in both directions.
#include <catch2/catch.hpp>

#include <cstdint>
#include <fstream>
#include <string>
#include <vector>

#include "failbank/core/rng.hpp"
#include "failbank/records/file_io.hpp"
#include "failbank/records/npy.hpp"
#include "failbank/records/sha256.hpp"
#include "test_support.hpp"

using namespace failbank::records;

TEST_CASE("npy files are byte identical to numpy save and load with allow_pickle False", "[records][npy][python]") {
  const auto dir = failbank::test::fresh_dir("npy");
  failbank::Rng rng(3);
  struct Case { std::string name; NpyArray a; };
  std::vector<Case> cases;
  {
    std::vector<double> v(6);
    for (auto& x : v) x = rng.normal();
    cases.push_back({"f8_2x3", make_npy<double>({2, 3}, v)});
    std::vector<float> f(70);
    for (auto& x : f) x = static_cast<float>(rng.normal());
    cases.push_back({"f4_10x7", make_npy<float>({10, 7}, f)});
    std::vector<std::uint8_t> img(224 * 224 * 3);
    for (auto& x : img) x = static_cast<std::uint8_t>(rng.uniform_index(256));
    cases.push_back({"u1_224x224x3", make_npy<std::uint8_t>({224, 224, 3}, img)});
    const std::vector<double> scalar{2.5};
    cases.push_back({"f8_scalar", make_npy<double>({}, scalar)});
    cases.push_back({"i8_0x7", make_npy<std::int64_t>({0, 7}, std::vector<std::int64_t>{})});
    std::vector<std::int64_t> big(3);
    big[0] = -5; big[1] = 1LL << 40; big[2] = 7;
    cases.push_back({"i8_long_axis", make_npy<std::int64_t>({3}, big)});
    std::vector<std::int32_t> i4(12345678 % 1000 + 1);
    for (auto& x : i4) x = static_cast<std::int32_t>(rng.uniform_index(1000)) - 500;
    cases.push_back({"i4_vec", make_npy<std::int32_t>({static_cast<std::int64_t>(i4.size())}, i4)});
  }
  std::string listing;
  for (const auto& c : cases) {
    const std::string bytes = npy_encode(c.a);
    detail::write_new_file(dir / (c.name + ".npy"), bytes, false);
    listing += c.name + " " + sha256_hex(c.a.data) + "\n";
  }
  {
    std::ofstream(dir / "listing.txt") << listing;
  }
  const auto r = failbank::test::run_python(dir, R"PY(
import hashlib, io, sys
import numpy as np
d = sys.argv[0].rsplit('/', 1)[0]
for line in open(d + '/listing.txt'):
    name, data_sha = line.split()
    raw = open(f'{d}/{name}.npy', 'rb').read()
    a = np.load(f'{d}/{name}.npy', allow_pickle=False)
    b = io.BytesIO(); np.save(b, a, allow_pickle=False)
    same = b.getvalue() == raw
    ok = hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest() == data_sha
    print(name, a.dtype.str, a.shape, 'bytes_equal' if same else 'BYTES_DIFFER', 'data_ok' if ok else 'DATA_BAD')
# The other direction: numpy writes, C++ reads.
np.save(d + '/from_numpy.npy', np.arange(12, dtype='<f8').reshape(3, 4) / 7.0, allow_pickle=False)
np.save(d + '/from_numpy_u1.npy', np.arange(5, dtype=np.uint8), allow_pickle=False)
)PY");
  INFO(r.out);
  REQUIRE(r.exit_code == 0);
  for (const auto& c : cases) {
    const auto pos = r.out.find(c.name + " ");
    REQUIRE(pos != std::string::npos);
    const std::string line = r.out.substr(pos, r.out.find('\n', pos) - pos);
    CHECK(line.find("bytes_equal") != std::string::npos);
    CHECK(line.find("data_ok") != std::string::npos);
    CHECK(line.find(c.a.dtype) != std::string::npos);
  }
  const NpyArray a = npy_decode(detail::read_file(dir / "from_numpy.npy"));
  CHECK(a.dtype == "<f8");
  CHECK(a.shape == std::vector<std::int64_t>{3, 4});
  const auto v = npy_values<double>(a);
  REQUIRE(v.size() == 12);
  for (std::size_t i = 0; i < 12; ++i) CHECK(v[i] == static_cast<double>(i) / 7.0);
  const NpyArray u = npy_decode(detail::read_file(dir / "from_numpy_u1.npy"));
  CHECK(u.dtype == "|u1");
  CHECK(npy_values<std::uint8_t>(u) == std::vector<std::uint8_t>{0, 1, 2, 3, 4});
}

TEST_CASE("npy round trip and malformed input errors", "[records][npy]") {
  const std::vector<float> f{1.f, 2.f, 3.f, 4.f};
  const NpyArray a = make_npy<float>({2, 2}, f);
  const std::string bytes = npy_encode(a);
  CHECK(bytes.size() % 64 == 16);  // data starts at a multiple of 64 (128) bytes
  CHECK(npy_decode(bytes) == a);
  const failbank::ErrorSite site{"blobs/ab/x.npy", "", ""};
  try {
    (void)npy_decode(bytes.substr(0, bytes.size() - 1), site);
    FAIL("no throw");
  } catch (const failbank::format_error& e) {
    CHECK(std::string(e.what()).find("blobs/ab/x.npy") != std::string::npos);
  }
  std::string bad_magic = bytes;
  bad_magic[1] = 'X';
  CHECK_THROWS_AS(npy_decode(bad_magic), failbank::format_error);
  std::string pickled = bytes;
  const auto p = pickled.find("<f4");
  pickled.replace(p, 3, "|O8");
  CHECK_THROWS_AS(npy_decode(pickled), failbank::format_error);
  CHECK_THROWS_AS(npy_values<double>(a), failbank::format_error);
  CHECK_THROWS_AS(make_npy<float>({3}, f), failbank::dimension_error);
}
