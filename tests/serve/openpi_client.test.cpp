// The openpi client against a real server process that follows openpi's protocol: metadata,
// /healthz, the Api-Key header, bit-exact ndarrays both ways, and every fault with a clear error.
#include <catch2/catch.hpp>

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstdint>
#include <numeric>
#include <string>
#include <vector>

#include "failbank/records/sha256.hpp"
#include "failbank/serve/openpi_source.hpp"
#include "server_process.hpp"

using namespace failbank;
using namespace failbank::serve;
using failbank::test::ServerProcess;

namespace {
OpenpiClientOptions at(const ServerProcess& s) {
  OpenpiClientOptions o;
  o.port = s.port();
  o.connect_timeout = std::chrono::milliseconds(5000);
  o.request_timeout = std::chrono::milliseconds(5000);
  return o;
}

std::vector<double> state8() { return {0.1, -0.2, 0.3, 0.05, -0.4, 0.25, 0.0, 1.0}; }

// The server's policy, recomputed: actions[h, j] = sum_i W[h, j, i] state[i] + B[h, j].
double linear(const std::vector<double>& s, int h, int j) {
  double a = 0.0;
  for (int i = 0; i < static_cast<int>(s.size()); ++i) a += static_cast<double>(((h + 1) * (j + 2) + 3 * i) % 11 - 5) / 50.0 * s[static_cast<std::size_t>(i)];
  return a + static_cast<double>(h - j) / 100.0;
}

// The server's digest: sha256(dtype.str + repr(shape tuple) + bytes).
std::string py_digest(const NdArray& a) {
  std::string shape = "(";
  for (std::size_t i = 0; i < a.shape.size(); ++i) shape += (i ? ", " : "") + std::to_string(a.shape[i]);
  shape += a.shape.size() == 1 ? ",)" : ")";
  return records::sha256_hex(a.dtype + shape + a.data);
}

struct StateObs {
  std::vector<double> state;
};
auto map_state = [](const StateObs& o) { return ObsDict{{"observation/state", NdArray::from(o.state, {8})}, {"prompt", std::string("x")}}; };

template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "no error";
}
}  // namespace

TEST_CASE("openpi client reads the metadata frame, /healthz and the deterministic policy's actions") {
  ServerProcess server({"--horizon", "10", "--actions-dtype", "<f8"});
  CHECK(openpi_healthz("127.0.0.1", server.port()));
  OpenpiClient client(at(server));
  CHECK(client.metadata().at("policy") == "linear");
  CHECK(client.metadata().at("action_horizon") == 10);
  REQUIRE(client.metadata_arrays().count("fixed") == 1);
  CHECK(client.metadata_arrays().at("fixed").values<float>() == std::vector<float>{1.5f, -2.0f});
  const auto s = state8();
  for (int call = 0; call < 3; ++call) {
    const Decoded r = client.infer({{"observation/state", NdArray::from(s, {8})}});
    const NdArray& a = r.arrays.at("actions");
    CHECK(a.dtype == "<f8");
    REQUIRE(a.shape == std::vector<std::int64_t>{10, 7});
    const auto v = a.values<double>();
    for (int h = 0; h < 10; ++h)
      for (int j = 0; j < 7; ++j) CHECK(v[static_cast<std::size_t>(h * 7 + j)] == Approx(linear(s, h, j)).margin(1e-12));
    CHECK(r.values.at("server_timing").contains("infer_ms"));
    CHECK(r.values.at("server_timing").contains("prev_total_ms") == (call > 0));
  }
}

TEST_CASE("openpi client round-trips ndarrays of every dtype and shape bit for bit, both ways") {
  ServerProcess server({});
  OpenpiClient client(at(server));
  ObsDict obs;
  obs["echo"] = true;
  std::vector<std::uint8_t> img(224 * 224 * 3);
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = static_cast<std::uint8_t>((i * 7919u) >> 3);
  obs["observation/image"] = NdArray::from(img, {224, 224, 3});
  obs["f4_23"] = NdArray::from(std::vector<float>{1.5f, -0.0f, 3.25e-7f, 1e30f, -2.0f, 0.1f}, {2, 3});
  obs["f8_scalar"] = NdArray::from(std::vector<double>{0.1}, {});
  obs["f8_empty"] = NdArray::from(std::vector<double>{}, {0, 7});
  obs["i8"] = NdArray::from(std::vector<std::int64_t>{-(std::int64_t{1} << 62), 0, 42}, {3});
  obs["i2"] = NdArray::from(std::vector<std::int16_t>{-32768, 32767}, {2, 1});
  obs["u2"] = NdArray::from(std::vector<std::uint16_t>{65535, 1}, {2});
  NdArray b1 = NdArray::from(std::vector<std::uint8_t>{1, 0, 1}, {3});
  b1.dtype = "|b1";  // numpy bool: one byte per element
  obs["b1"] = b1;
  NdArray be;  // big-endian float32, as numpy's '>f4' carries it
  be.dtype = ">f4";
  be.shape = {2};
  be.data = std::string("\x3f\xc0\x00\x00\xc0\x00\x00\x00", 8);  // 1.5, -2.0
  obs["be_f4"] = be;
  obs["prompt"] = std::string("put the cube in the bowl");
  obs["count"] = std::int64_t{-7};
  obs["scale"] = 0.5;
  const Decoded r = client.infer(obs);
  for (const auto& [k, v] : obs) {
    if (const auto* a = std::get_if<NdArray>(&v)) {
      INFO(k);
      REQUIRE(r.arrays.count("echo/" + k) == 1);
      CHECK(r.arrays.at("echo/" + k) == *a);                     // bytes, dtype string and shape
      CHECK(r.values.at("digest/" + k) == py_digest(*a));         // what the server's numpy saw
    }
  }
  CHECK(r.arrays.at("echo/be_f4").to_doubles() == std::vector<double>{1.5, -2.0});
  CHECK(r.values.at("echo/prompt") == "put the cube in the bowl");
  CHECK(r.values.at("echo/count") == -7);
  CHECK(r.values.at("echo/scale") == 0.5);
  // Server-made arrays: arange(24) - 7 (signed), arange(24) (unsigned), (arange(24) - 7.25) / 3 (float).
  for (const char* d : {"|u1", "|i1", "<i2", "<u2", "<i4", "<i8", "<f4", "<f8", ">f4", ">i4", "|b1"}) {
    INFO(d);
    const NdArray& a = r.arrays.at(std::string("made/") + d);
    CHECK(a.dtype == d);
    CHECK(a.shape == std::vector<std::int64_t>{2, 3, 4});
    const auto v = a.to_doubles();
    for (int i = 0; i < 24; ++i) {
      const std::string ds = d;
      double want = 0.0;
      if (ds == "|b1") want = i % 3 == 0 ? 1.0 : 0.0;
      else if (ds[1] == 'f') want = ds.back() == '4' ? static_cast<double>(static_cast<float>((i - 7.25) / 3.0)) : (i - 7.25) / 3.0;
      else want = ds[1] == 'i' ? i - 7 : i;
      CHECK(v[static_cast<std::size_t>(i)] == want);
    }
  }
  CHECK_THROWS_AS(r.arrays.at("made/<f4").values<double>(), format_error);  // no silent conversion
}

TEST_CASE("openpi client sends the Api-Key header only when set") {
  ServerProcess server({"--require-api-key", "s3cret"});
  auto o = at(server);
  const std::string no_key = error_of([&] { OpenpiClient c(o); });
  CHECK(no_key.find("ws://127.0.0.1:" + std::to_string(server.port())) != std::string::npos);
  CHECK(no_key.find("upgrade failed") != std::string::npos);
  o.api_key = "s3cret";
  OpenpiClient c(o);
  CHECK(c.infer({{"observation/state", NdArray::from(state8(), {8})}}).arrays.count("actions") == 1);
}

TEST_CASE("openpi client refuses to send object, complex or inconsistent arrays") {
  NdArray c;
  c.dtype = "<c8";
  c.shape = {1};
  c.data = std::string(8, '\0');
  CHECK_THROWS_WITH(pack_obs({{"z", c}}), Catch::Contains("complex"));
  c.dtype = "|O";
  CHECK_THROWS_WITH(pack_obs({{"z", c}}), Catch::Contains("object"));
  c.dtype = "<f4";
  c.shape = {3};
  CHECK_THROWS_WITH(pack_obs({{"z", c}}), Catch::Contains("needs 12 bytes, got 8"));
}

TEST_CASE("openpi source replans every k actions and names server and step in every fault") {
  const std::string url_prefix = "ws://127.0.0.1:";
  Rng rng(1);
  const StateObs obs{state8()};
  SECTION("replanning") {
    ServerProcess server({"--horizon", "10"});
    OpenpiSource src(at(server), map_state, OpenpiSourceOptions{5, "actions", 10, false, "cell"});
    src.reset(rng);
    for (int t = 0; t < 12; ++t) {
      const ActionChunk c = src.chunk(obs, rng);
      CHECK(c.rows() == 10 - t % 5);
      CHECK(c(0, 0) == Approx(linear(obs.state, t % 5, 0)).epsilon(1e-6));
    }
    CHECK(src.requests() == 3);
  }
  struct Fault {
    std::vector<std::string> args;
    std::string needle;
  };
  const std::vector<Fault> faults = {
      {{"--fault", "malformed", "--fault-at", "3"}, "malformed reply"},
      {{"--fault", "bad-bytes", "--fault-at", "3"}, "needs 280 bytes, got 5"},
      {{"--fault", "wrong-shape", "--fault-at", "3"}, "actions have shape (10, 6), expected (10, 7)"},
      {{"--fault", "wrong-dtype", "--fault-at", "3"}, "dtype '<c8' is complex"},
      {{"--fault", "error", "--fault-at", "3"}, "RuntimeError: policy failed on request 3"},
      {{"--die-after", "3"}, "connection"},
      {{"--delay-ms", "1500"}, "no reply within the request timeout of 300 ms"},
  };
  for (const auto& f : faults) {
    DYNAMIC_SECTION("fault " << f.args[0] << " " << f.args[1]) {
      ServerProcess server(f.args);
      auto o = at(server);
      if (f.args[0] == "--delay-ms") o.request_timeout = std::chrono::milliseconds(300);
      OpenpiSource src(o, map_state, OpenpiSourceOptions{1, "actions", 10, false, "T0_L1_o00"});
      src.reset(rng);
      const int ok_steps = f.args[0] == "--delay-ms" ? 0 : 2;
      for (int t = 0; t < ok_steps; ++t) REQUIRE(src.chunk(obs, rng).rows() == 10);
      const std::string what = error_of([&] { src.chunk(obs, rng); });
      INFO(what);
      CHECK(what.find(url_prefix + std::to_string(server.port())) != std::string::npos);
      CHECK(what.find("T0_L1_o00 step " + std::to_string(ok_steps)) != std::string::npos);
      CHECK(what.find(f.needle) != std::string::npos);
      if (f.args[1] == "error") CHECK(what.find("closed with code 1011") != std::string::npos);
      // A broken connection stays closed: the next call fails at once, clearly. (A wrong-shape
      // chunk arrives on a healthy connection, which stays usable.)
      if (f.args[1] != "wrong-shape") CHECK_THROWS_WITH(src.chunk(obs, rng), Catch::Contains("closed by an earlier error"));
    }
  }
}

// websockets' keepalive (openpi's server keeps the default: a ping every 20 s, closed with 1011
// when no pong comes within 20 s) also runs while the policy computes. Here the server pings every
// 100 ms, wants the pong within 300 ms and spends 1.5 s on request 2: the client, waiting in
// infer(), must answer every ping and get the reply on the same connection.
TEST_CASE("openpi client answers the server's pings while one step takes longer than the ping interval") {
  ServerProcess server({"--delay-ms", "1500", "--delay-at", "2", "--ping-interval", "0.1", "--ping-timeout", "0.3"});
  OpenpiClient client(at(server));
  const std::vector<float> s{0.1f, -0.2f, 0.3f, 0.05f, -0.4f, 0.25f, 0.0f, 1.0f};
  const ObsDict obs{{"observation/state", NdArray::from(s, {8})}};
  for (int i = 1; i <= 3; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    const Decoded r = client.infer(obs, "request " + std::to_string(i));
    const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now() - t0).count();
    INFO("request " << i << ": " << ms << " ms");
    CHECK(r.arrays.at("actions").shape == std::vector<std::int64_t>{10, 7});
    const int pongs = r.values.at("server_timing").at("pongs").get<int>();
    if (i == 2) {
      CHECK(ms >= 1500);
      CHECK(pongs >= 10);  // 1.5 s at one ping per 100 ms (+ the round trip), every one answered
    } else {
      CHECK(pongs == 0);
    }
  }
  CHECK(client.is_open());
}

TEST_CASE("openpi client: connect timeout, refused connection and per-request timeout") {
  // A socket that listens but never accepts: TCP connects, the upgrade never answers.
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  REQUIRE(fd >= 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  REQUIRE(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0);
  REQUIRE(::listen(fd, 4) == 0);
  socklen_t len = sizeof addr;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  OpenpiClientOptions o;
  o.port = ntohs(addr.sin_port);
  o.connect_timeout = std::chrono::milliseconds(300);
  const auto t0 = std::chrono::steady_clock::now();
  CHECK_THROWS_AS(OpenpiClient(o), openpi_timeout);
  CHECK(std::chrono::steady_clock::now() - t0 < std::chrono::seconds(3));
  CHECK_THROWS_WITH(OpenpiClient(o), Catch::Contains("connect: the WebSocket upgrade timed out after 300 ms"));
  ::close(fd);
  // Nobody listens there any more.
  CHECK_THROWS_WITH(OpenpiClient(o), Catch::Contains("cannot connect"));
  CHECK_THROWS_AS(openpi_healthz("127.0.0.1", o.port, std::chrono::milliseconds(300)), openpi_error);
}
