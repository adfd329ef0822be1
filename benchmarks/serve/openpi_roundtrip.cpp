// One openpi inference round trip on localhost with the C++ OpenpiClient: an observation of two
// uint8 224×224×3 images, a float32 state (8) and a prompt, against a running server. Prints the
// median (and p10/p90) of the wall round trip and of the overhead beyond the server's own time
// (round trip − server_timing.infer_ms), in ms. run_roundtrip.py starts the server and the peer.
//   bench_openpi_roundtrip --port P [--n 300] [--warmup 20]
#include <CLI/CLI.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <vector>

#include "failbank/serve/openpi_client.hpp"

namespace {
double quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
}
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"openpi round-trip overhead of the C++ OpenpiClient"};
  int port = 8000, n = 300, warmup = 20;
  app.add_option("--port", port, "server port on 127.0.0.1")->required();
  app.add_option("--n", n, "timed requests");
  app.add_option("--warmup", warmup, "untimed requests first");
  CLI11_PARSE(app, argc, argv);
  using namespace failbank::serve;
  OpenpiClientOptions o;
  o.port = static_cast<std::uint16_t>(port);
  OpenpiClient client(o);
  std::vector<std::uint8_t> img(224 * 224 * 3);
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = static_cast<std::uint8_t>(i * 31u);
  const std::vector<float> state{0.1f, -0.2f, 0.3f, 0.0f, 0.5f, -0.1f, 0.02f, -0.02f};
  std::vector<double> total, overhead;
  for (int i = 0; i < warmup + n; ++i) {
    // The observation is built per request, as a collection loop would (mapping included).
    const auto t0 = std::chrono::steady_clock::now();
    // (emplace moves each array in; an initializer list would copy every image once more)
    ObsDict obs;
    obs.emplace("observation/image", NdArray::from(img, {224, 224, 3}));
    obs.emplace("observation/wrist_image", NdArray::from(img, {224, 224, 3}));
    obs.emplace("observation/state", NdArray::from(state, {8}));
    obs.emplace("prompt", std::string("put the mango in the bowl"));
    const Decoded r = client.infer(obs);
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (r.arrays.at("actions").shape.size() != 2) return 1;
    if (i < warmup) continue;
    total.push_back(ms);
    overhead.push_back(ms - r.values.at("server_timing").at("infer_ms").get<double>());
  }
  std::printf("cpp   n=%d  round trip median %.3f ms (p10 %.3f, p90 %.3f)  overhead median %.3f ms (p10 %.3f, p90 %.3f)\n", n,
              quantile(total, 0.5), quantile(total, 0.1), quantile(total, 0.9), quantile(overhead, 0.5), quantile(overhead, 0.1),
              quantile(overhead, 0.9));
  return 0;
}
