#include <catch2/catch.hpp>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "failbank/update/safetensors.hpp"

using namespace failbank::update;

namespace {
std::filesystem::path tmp_dir() {
  const char* t = std::getenv("FAILBANK_TEST_TMP");
  std::filesystem::path p = t ? t : std::filesystem::temp_directory_path() / "failbank_update";
  p /= "safetensors";
  std::filesystem::create_directories(p);
  return p;
}
std::vector<Tensor> sample_tensors() {
  return {Tensor{"layers.0.weight", Dtype::f64, {2, 3}, {1.0, -2.5, 3.25, 1e-300, -0.0, 7.0}},
          Tensor{"layers.0.bias", Dtype::f32, {3}, {0.5, 0.25, -8.0}},
          Tensor{"empty", Dtype::f64, {0, 4}, {}}};
}
std::string slurp(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {(std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>()};
}
void dump(const std::filesystem::path& p, const std::string& s) {
  std::ofstream out(p, std::ios::binary);
  out.write(s.data(), static_cast<std::streamsize>(s.size()));
}
std::string with_header(const std::string& header, const std::string& data) {
  std::string out(8, '\0');
  const std::uint64_t n = header.size();
  std::memcpy(out.data(), &n, 8);
  return out + header + data;
}
}  // namespace

TEST_CASE("safetensors round trip keeps names shapes dtypes values and metadata", "[update][safetensors]") {
  const auto path = tmp_dir() / "roundtrip.safetensors";
  write_safetensors(path, sample_tensors(), {{"format", "test"}, {"rank", "4"}});
  const auto f = read_safetensors(path);
  REQUIRE(f.tensors.size() == 3);
  const auto& w = f.expect("layers.0.weight", {2, 3}, Dtype::f64);
  REQUIRE(w.values == sample_tensors()[0].values);
  const auto& b = f.expect("layers.0.bias", {3}, Dtype::f32);
  REQUIRE(b.values == std::vector<double>{0.5, 0.25, -8.0});
  REQUIRE(f.expect("empty", {0, 4}).values.empty());
  REQUIRE(f.meta("rank") == "4");
  // header length is a multiple of 8 so the data area is aligned
  const std::string bytes = slurp(path);
  std::uint64_t n = 0;
  std::memcpy(&n, bytes.data(), 8);
  REQUIRE(n % 8 == 0);
  REQUIRE_THROWS_WITH(f.expect("layers.0.weight", {3, 2}), Catch::Contains("shape") && Catch::Contains("layers.0.weight"));
  REQUIRE_THROWS_WITH(f.expect("nope", {1}), Catch::Contains("missing") && Catch::Contains("roundtrip.safetensors"));
  REQUIRE_THROWS_WITH(f.expect("layers.0.bias", {3}, Dtype::f64), Catch::Contains("dtype"));
}

TEST_CASE("safetensors files are read by Python with struct json and numpy", "[update][safetensors]") {
  const auto dir = tmp_dir();
  const auto path = dir / "python.safetensors";
  write_safetensors(path, sample_tensors(), {{"who", "failbank"}});
  const auto script = dir / "read.py";
  {
    std::ofstream py(script);
    py << "import json, struct, sys\nimport numpy as np\n"
          "raw = open(sys.argv[1], 'rb').read()\n"
          "(n,) = struct.unpack('<Q', raw[:8])\n"
          "head = json.loads(raw[8:8 + n])\n"
          "data = raw[8 + n:]\n"
          "out = {'meta': head.pop('__metadata__')}\n"
          "for name, e in sorted(head.items()):\n"
          "    dt = {'F32': '<f4', 'F64': '<f8'}[e['dtype']]\n"
          "    b, t = e['data_offsets']\n"
          "    arr = np.frombuffer(data[b:t], dtype=dt).reshape(e['shape'])\n"
          "    out[name] = [list(arr.shape), [float(x) for x in arr.ravel()]]\n"
          "print(json.dumps(out))\n";
  }
  const auto outp = dir / "python_out.json";
  const std::string cmd = std::string(FAILBANK_PYTHON) + " " + script.string() + " " + path.string() + " > " + outp.string();
  REQUIRE(std::system(cmd.c_str()) == 0);
  const auto j = nlohmann::json::parse(slurp(outp));
  REQUIRE(j["meta"]["who"] == "failbank");
  REQUIRE(j["layers.0.weight"][0] == std::vector<int>{2, 3});
  REQUIRE(j["layers.0.weight"][1].get<std::vector<double>>() == sample_tensors()[0].values);
  REQUIRE(j["layers.0.bias"][1].get<std::vector<double>>() == std::vector<double>{0.5, 0.25, -8.0});
  REQUIRE(j["empty"][0] == std::vector<int>{0, 4});
}

TEST_CASE("corrupt safetensors headers give errors naming file and field", "[update][safetensors]") {
  const auto dir = tmp_dir();
  const auto p = dir / "corrupt.safetensors";
  auto expect_error = [&](const std::string& bytes, const std::string& what) {
    dump(p, bytes);
    try {
      read_safetensors(p);
      FAIL("expected format_error for " << what);
    } catch (const failbank::format_error& e) {
      INFO(e.what());
      REQUIRE_THAT(e.what(), Catch::Contains("corrupt.safetensors") && Catch::Contains(what));
    }
  };
  expect_error("abc", "header_length");
  std::string huge(8, '\0');
  huge[6] = 1;  // 2^48 bytes
  expect_error(huge + "{}", "exceeds the file size");
  expect_error(with_header("{not json", ""), "not valid JSON");
  expect_error(with_header(R"({"t":{"dtype":"BF16","shape":[1],"data_offsets":[0,2]}})", "xx"), "unsupported dtype");
  expect_error(with_header(R"({"t":{"dtype":"F32","shape":[2],"data_offsets":[0,4]}})", "xxxx"), "byte length");
  expect_error(with_header(R"({"t":{"dtype":"F32","shape":[1],"data_offsets":[0,8]}})", "xxxx"), "outside the data area");
  expect_error(with_header(R"({"t":{"dtype":"F32","shape":[-1],"data_offsets":[0,4]}})", "xxxx"), "shape");
  expect_error(with_header(R"({"t":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})", "xxxxxxxx"), "hole");
  expect_error(with_header(R"({"t":{"dtype":"F32","shape":[1]}})", "xxxx"), "data_offsets");
  // a file that is truncated after writing
  write_safetensors(p, sample_tensors());
  std::string bytes = slurp(p);
  bytes.resize(bytes.size() - 4);
  expect_error(bytes, "data_offsets");
  REQUIRE_THROWS_AS(read_safetensors(dir / "does_not_exist.safetensors"), failbank::io_error);
}

TEST_CASE("safetensors writes replace atomically and concurrent writers never mix files", "[update][safetensors]") {
  const auto dir = tmp_dir() / "atomic";
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  const auto path = dir / "adapter.safetensors";
  auto tensors_for = [](int k) {
    std::vector<double> v(64);
    for (std::size_t i = 0; i < v.size(); ++i) v[i] = k * 1000.0 + static_cast<double>(i);
    return std::vector<Tensor>{Tensor{"w", Dtype::f64, {8, 8}, v}};
  };
  // Four threads replace the same file over and over. Each writer has its own temp name, so every
  // rename publishes one writer's complete file (a shared "<path>.tmp" let writers truncate each
  // other's temp file or rename it away under one another).
  std::vector<std::thread> pool;
  for (int k = 0; k < 4; ++k)
    pool.emplace_back([&, k] {
      for (int r = 0; r < 25; ++r) write_safetensors(path, tensors_for(k), {{"writer", std::to_string(k)}});
    });
  for (auto& t : pool) t.join();
  const auto f = read_safetensors(path);
  const int k = std::stoi(f.meta("writer"));
  REQUIRE(f.expect("w", {8, 8}, Dtype::f64).values == tensors_for(k)[0].values);
  std::size_t entries = 0;
  for ([[maybe_unused]] const auto& e : std::filesystem::directory_iterator(dir)) ++entries;
  REQUIRE(entries == 1);  // no temp file left behind

  // A destination that cannot be replaced (a non-empty directory): the error names it, the
  // directory is untouched and the finished temp file is removed again.
  const auto blocked = dir / "blocked.safetensors";
  std::filesystem::create_directories(blocked);
  dump(blocked / "keep.txt", "keep");
  REQUIRE_THROWS_WITH(write_safetensors(blocked, tensors_for(9)), Catch::Contains("blocked.safetensors"));
  REQUIRE(slurp(blocked / "keep.txt") == "keep");
  entries = 0;
  for ([[maybe_unused]] const auto& e : std::filesystem::directory_iterator(dir)) ++entries;
  REQUIRE(entries == 2);  // adapter.safetensors and the blocked directory only
}

TEST_CASE("safetensors shapes whose element or byte count overflows are refused", "[update][safetensors]") {
  const auto dir = tmp_dir();
  // [2^32, 2^32] F32: the unchecked product wrapped to 0, so a 0-byte span was accepted as a
  // tensor of 2^64 elements holding none of them.
  const auto wrap = dir / "wrap.safetensors";
  dump(wrap, with_header(R"({"x":{"dtype":"F32","shape":[4294967296,4294967296],"data_offsets":[0,0]}})", ""));
  try {
    (void)read_safetensors(wrap);
    FAIL("expected a format_error");
  } catch (const failbank::format_error& e) {
    REQUIRE_THAT(e.what(), Catch::Contains("wrap.safetensors") && Catch::Contains("'shape'") && Catch::Contains("x"));
  }
  // [2^62] F32: the element count fits, the byte count (·4) wraps to 0; the reader then asked for
  // 2^62 values (std::length_error escaped). Only failbank errors may leave the reader.
  const auto bytes = dir / "bytes.safetensors";
  dump(bytes, with_header(R"({"y":{"dtype":"F32","shape":[4611686018427387904],"data_offsets":[0,0]}})", ""));
  REQUIRE_THROWS_AS(read_safetensors(bytes), failbank::format_error);
  REQUIRE_THROWS_WITH(read_safetensors(bytes), Catch::Contains("'shape'"));
  // A zero extent next to a huge one is a legal empty tensor (prod = 0, no overflow on the way).
  const auto empty = dir / "empty_huge.safetensors";
  dump(empty, with_header(R"({"z":{"dtype":"F64","shape":[0,4294967296],"data_offsets":[0,0]}})", ""));
  REQUIRE(read_safetensors(empty).expect("z", {0, 4294967296}).values.empty());
  // The writer refuses such a tensor too instead of writing a header no reader can honour.
  REQUIRE_THROWS_AS(write_safetensors(dir / "w.safetensors", {Tensor{"x", Dtype::f32, {4294967296, 4294967296}, {}}}),
                    failbank::invalid_argument);
  REQUIRE_FALSE(std::filesystem::exists(dir / "w.safetensors"));
  REQUIRE_THROWS_AS((Tensor{"x", Dtype::f32, {4294967296, 4294967296}, {}}.numel()), failbank::invalid_argument);
}
