// Per-record costs of the store's hot paths (Google Benchmark; report medians with
// --benchmark_repetitions=5 --benchmark_report_aggregates_only=true).
#include <benchmark/benchmark.h>

#include <string>
#include <vector>

#include "failbank/records/raw_step_json.hpp"
#include "failbank/records/sha256.hpp"
#include "failbank/records/synthetic.hpp"

using namespace failbank;
using namespace failbank::records;

namespace {
std::vector<RawStep> sample_steps(std::size_t n) {
  static const auto dir = std::filesystem::temp_directory_path() / ("failbank-micro-" + records::detail::unique_suffix());
  synthetic::StoreSpec spec;
  BlobStore blobs(dir / "blobs", BlobStoreOptions{false});
  Rng rng(1);
  const auto pool = synthetic::make_blob_pool(blobs, spec, rng);
  const auto hdr = synthetic::make_episode_header(spec, 0);
  std::vector<RawStep> out;
  for (std::size_t i = 0; i < n; ++i)
    out.push_back(synthetic::make_step(hdr, pool, i, rng.uniform(0.0, 0.4), i % 3 == 0, 0.2, 0.19, 0.0, rng));
  std::filesystem::remove_all(dir);
  return out;
}
}  // namespace

static void BM_RawStepWriteDirect(benchmark::State& st) {
  const auto steps = sample_steps(256);
  std::string out;
  std::size_t i = 0, bytes = 0;
  for (auto _ : st) {
    out.clear();
    append_raw_step_json(out, steps[i++ % steps.size()]);
    bytes += out.size();
    benchmark::DoNotOptimize(out.data());
  }
  st.SetItemsProcessed(static_cast<std::int64_t>(st.iterations()));
  st.SetBytesProcessed(static_cast<std::int64_t>(bytes));
}
BENCHMARK(BM_RawStepWriteDirect);

static void BM_RawStepWriteTree(benchmark::State& st) {
  const auto steps = sample_steps(256);
  std::size_t i = 0;
  for (auto _ : st) {
    auto s = canonical_json(to_json_value(steps[i++ % steps.size()]));
    benchmark::DoNotOptimize(s.data());
  }
  st.SetItemsProcessed(static_cast<std::int64_t>(st.iterations()));
}
BENCHMARK(BM_RawStepWriteTree);

static void BM_RawStepParseDirect(benchmark::State& st) {
  std::vector<std::string> lines;
  for (const auto& s : sample_steps(256)) lines.push_back(raw_step_json(s));
  std::size_t i = 0, bytes = 0;
  for (auto _ : st) {
    const auto& l = lines[i++ % lines.size()];
    auto s = parse_raw_step_line(l, {});
    bytes += l.size();
    benchmark::DoNotOptimize(s.step_index);
  }
  st.SetItemsProcessed(static_cast<std::int64_t>(st.iterations()));
  st.SetBytesProcessed(static_cast<std::int64_t>(bytes));
}
BENCHMARK(BM_RawStepParseDirect);

static void BM_RawStepParseGeneral(benchmark::State& st) {
  std::vector<std::string> lines;
  for (const auto& s : sample_steps(256)) lines.push_back(raw_step_json(s));
  std::size_t i = 0;
  for (auto _ : st) {
    auto s = parse_raw_step_line_general(lines[i++ % lines.size()], {});
    benchmark::DoNotOptimize(s.step_index);
  }
  st.SetItemsProcessed(static_cast<std::int64_t>(st.iterations()));
}
BENCHMARK(BM_RawStepParseGeneral);

static void BM_RawStepParseTree(benchmark::State& st) {
  std::vector<std::string> lines;
  for (const auto& s : sample_steps(256)) lines.push_back(raw_step_json(s));
  std::size_t i = 0;
  for (auto _ : st) {
    auto s = parse_raw_step(Json::parse(lines[i++ % lines.size()]), {});
    benchmark::DoNotOptimize(s.step_index);
  }
  st.SetItemsProcessed(static_cast<std::int64_t>(st.iterations()));
}
BENCHMARK(BM_RawStepParseTree);

static void BM_Sha256(benchmark::State& st) {
  const std::string data(static_cast<std::size_t>(st.range(0)), 'x');
  for (auto _ : st) {
    auto h = sha256_hex(data);
    benchmark::DoNotOptimize(h.data());
  }
  st.SetBytesProcessed(static_cast<std::int64_t>(st.iterations()) * st.range(0));
}
BENCHMARK(BM_Sha256)->Arg(64)->Arg(1 << 20);

static void BM_RecordId(benchmark::State& st) {
  std::size_t row = 0;
  for (auto _ : st) {
    auto id = record_id("0123456789abcdef01234567", row++);
    benchmark::DoNotOptimize(id.data());
  }
  st.SetItemsProcessed(static_cast<std::int64_t>(st.iterations()));
}
BENCHMARK(BM_RecordId);
