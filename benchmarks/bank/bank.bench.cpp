// Stage 3 costs (Google Benchmark; report medians with --benchmark_repetitions=5
// --benchmark_report_aggregates_only=true): one positive-anchored batch, selecting V, and merging
// two rounds of derived records (records/s, blob union included).
#include <benchmark/benchmark.h>

#include <filesystem>
#include <string>
#include <vector>

#include "failbank/bank/batch_sampler.hpp"
#include "failbank/bank/heldout.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/records/blob_store.hpp"
#include "failbank/records/sha256.hpp"

using namespace failbank;
namespace fs = std::filesystem;

namespace {
std::vector<double> paper_weights() {
  // The paper's bank: 6,535 records, 2,863 triggered (η > 0 for some), the rest quiet at λ_q = 0.
  std::vector<double> w(6535, 0.0);
  for (std::size_t i = 0; i < 2863; ++i) w[i * 2] = (i % 3 == 0) ? 1.0 : 0.25;
  return w;
}

records::DerivedRecord template_record() {
  records::DerivedRecord d;
  d.offset = "1";
  d.triggered = true;
  d.quiet = false;
  d.curriculum_stage = "S1_early";
  d.formal_projection.status = "projected";
  d.formal_projection.triggered = true;
  d.formal_projection.min_barrier = 0.05;
  d.teacher.bucket = "high";
  d.teacher.weight = 1.0;
  d.teacher.score = 0.8;
  records::BlobRef b;
  b.sha256 = std::string(64, 'a');
  b.path = "aa/" + b.sha256 + ".npy";
  b.dtype = "|u1";
  b.shape = {224, 224, 3};
  b.nbytes = 150656;
  d.observation_refs = {{"observation/image", b}, {"observation/wrist_image", b}, {"observation/state", b}};
  d.raw_observation_refs = {{"agentview_image", b}, {"robot0_eef_pos", b}};
  d.nominal_action_chunk_ref = b;
  return d;
}

fs::path make_round(const fs::path& dir, const std::string& label, std::size_t n) {
  auto d = template_record();
  std::vector<records::DerivedRecord> train;
  for (std::size_t i = 0; i < n; ++i) {
    std::string key = label;  // appended in place: GCC 12 false -Warray-bounds on label + to_string(...)
    key += std::to_string(i / 300);
    d.episode_id = records::sha256_hex(key).substr(0, 24);
    d.record_id = records::record_id(d.episode_id, i % 300);
    d.step_index = static_cast<std::int64_t>(i % 300) + 10;
    train.push_back(d);
  }
  admit::write_derived(bank::bank_fold_dir(dir, "offset_0") / "train.jsonl", train);
  admit::write_derived(bank::bank_fold_dir(dir, "offset_0") / "validation.jsonl", std::span(train).first(n / 10));
  records::BlobStore blobs(dir / "blobs", records::BlobStoreOptions{false});
  for (std::size_t i = 0; i < 200; ++i) {
    const std::vector<std::uint8_t> px(192, static_cast<std::uint8_t>(i));
    std::vector<std::uint8_t> v = px;
    v[0] = static_cast<std::uint8_t>(label.size() + i);
    blobs.put(records::make_npy<std::uint8_t>({192}, v));
  }
  return dir;
}
}  // namespace

static void BM_SamplerBatch(benchmark::State& st) {
  const auto w = paper_weights();
  bank::PositiveAnchoredSampler s(w, 32);
  Rng rng(0);
  std::vector<std::size_t> out(32);
  for (auto _ : st) {
    s.next(rng, out);
    benchmark::DoNotOptimize(out.data());
  }
  st.SetItemsProcessed(static_cast<std::int64_t>(st.iterations()));
}
BENCHMARK(BM_SamplerBatch);

static void BM_SelectHeldout(benchmark::State& st) {
  const auto w = paper_weights();
  std::uint64_t seed = 0;
  for (auto _ : st) {
    auto v = bank::select_heldout_indices(w, 32, seed++);
    benchmark::DoNotOptimize(v.data());
  }
}
BENCHMARK(BM_SelectHeldout);

static void BM_MergeTwoRounds(benchmark::State& st) {
  const auto n = static_cast<std::size_t>(st.range(0));
  const fs::path base = fs::temp_directory_path() / ("failbank-bench-merge-" + records::detail::unique_suffix());
  const auto r1 = make_round(base / "r1", "one", n);
  const auto r2 = make_round(base / "r2", "two", n);
  for (auto _ : st) {
    auto rep = bank::merge_bank({{"r1", r1}, {"r2", r2}}, base / "bank");
    benchmark::DoNotOptimize(rep.blobs);
  }
  // records read per merge: both splits of both rounds
  st.SetItemsProcessed(static_cast<std::int64_t>(st.iterations()) * static_cast<std::int64_t>(2 * (n + n / 10)));
  fs::remove_all(base);
}
BENCHMARK(BM_MergeTwoRounds)->Arg(20000)->Unit(benchmark::kMillisecond)->UseRealTime()->MeasureProcessCPUTime();
// Two rounds the size of a 1M-step whole pass's admitted round (~272k train + 27k validation
// records each): one merge per run (seconds each). CPU time is the whole process (both threads).
BENCHMARK(BM_MergeTwoRounds)->Arg(272000)->Iterations(1)->Unit(benchmark::kSecond)->UseRealTime()->MeasureProcessCPUTime();
