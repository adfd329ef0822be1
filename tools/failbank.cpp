// failbank: the command-line face of Stages 2–3 on a schema-v1 store.
//   failbank derive STORE [--fold O]... [--risk-threshold X] [--settle-offset N] [--release-compat]
//   failbank merge --out BANK --round TAG=ROOT... [--fold offset_0] [--release-compat]
//   failbank admit SRC DST [--fold offset_0] [--mode s1s2] [--release-compat] [--threads N]
//   failbank inspect PATH [--quiet-weight L]          (PATH: a .jsonl, a fold dir or a root)
//   failbank sensitivity STORE [--heldout 0] [--mode s1s2]
//   failbank controls SRC DST [--fold offset_0] [--seed 17] [--quiet-weight L]
//   failbank calibrate STORE [--crossing-fraction 0.5] [--early-fraction 0.5] [--no-verify-blobs]  (JSON on stdout)
//   failbank export BANK OUT [--fold offset_0] [--quiet-weight L] [--model-dim 32] ...
//   failbank guard EXPORT --candidate C.safetensors --reference R.safetensors
//   failbank store gc STORE [--min-age S] [--dry-run]   (temp files of killed writers)
//   failbank inspect STORE                               (episodes, steps, COMPLETE/partial, bytes)
// Every command that writes refuses an output that overlaps an input or exists without its own
// marker (records/output_guard.hpp; --force replaces an unmarked one, never an overlapping one)
// and publishes each output directory with one rename; blobs are verified unless --no-verify-blobs.
// derive, admit and sensitivity take --thresholds FILE (the JSON calibrate prints, or its
// "thresholds" object); explicit flags override the file.
// Errors print "failbank <command>: <message>" on stderr and exit non-zero.
#include <CLI/CLI.hpp>

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/calibrate.hpp"
#include "failbank/admit/controls_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/sensitivity.hpp"
#include "failbank/bank/merge.hpp"
#include "failbank/bank/export.hpp"
#include "failbank/records/output_guard.hpp"
#include "failbank/records/store_sweep.hpp"
#include "failbank/update/external_guard.hpp"

namespace fs = std::filesystem;
using namespace failbank::admit;

namespace {

struct ThresholdFlags {
  std::string file;
  std::vector<CLI::Option*> options;
  double risk_threshold = Thresholds{}.risk_threshold;
  int settle_offset = 0;
  int stage_early = StageBins{}.early;
  int stage_mid = StageBins{}.mid;
  double margin_safe = Thresholds{}.margin_safe;
  double margin_safe_unitless = Thresholds{}.margin_safe_unitless;
  std::string barrier_scale = "episode";
  bool release_compat = false;

  void add(CLI::App* app) {
    app->add_option("--thresholds", file, "thresholds JSON (as `failbank calibrate` prints); flags given override it");
    options.push_back(app->add_option("--risk-threshold", risk_threshold,
                                      "crossing when the object-hazard distance is below this (the env's distance "
                                      "unit: m in the arena; default 0.1087, the paper's L1-T2 value)"));
    options.push_back(app->add_option("--settle-offset", settle_offset,
                    "lead = crossing row - row - offset; 10 reproduces the release's shift (default 0, the paper)"));
    options.push_back(app->add_option("--stage-early", stage_early, "S1_early when lead >= this (control steps)"));
    options.push_back(app->add_option("--stage-mid", stage_mid, "S2_mid when this <= lead < early (control steps)"));
    options.push_back(app->add_option("--margin-safe", margin_safe, "s = clip(barrier / this) for a metric barrier (m)"));
    options.push_back(app->add_option("--margin-safe-unitless", margin_safe_unitless,
                    "s = clip(barrier / this) for a unitless barrier (the barrier's own scale)"));
    options.push_back(app->add_option("--barrier-scale", barrier_scale,
                    "episode (each episode's declared metadata.barrier_scale; absent = metric) | metric | unitless"));
    app->add_flag("--release-compat", release_compat,
                  "the release's choices: settle offset 10, tasks without cost pairs are all POST_crossing, "
                  "and its JSON types and manifest layout (bool recovery, int 0, margin_delta 0.0)");
  }
  Thresholds get() const {
    Thresholds t = release_compat ? release_thresholds() : Thresholds{};
    const bool from_file = !file.empty();
    if (from_file) {
      const std::string text = failbank::records::detail::read_file(file);
      const nlohmann::json j = nlohmann::json::parse(text, nullptr, false);
      if (j.is_discarded()) throw failbank::format_error(failbank::ErrorSite{file, "", ""}, "not valid JSON");
      t = thresholds_from_json(j, t, file);
    }
    // Without a file every flag applies (its default is the paper's value); with one, only the
    // flags given on the command line.
    auto given = [&](std::size_t i) { return !from_file || (i < options.size() && options[i]->count() > 0); };
    if (given(0)) t.risk_threshold = risk_threshold;
    if (given(1) && (!release_compat || settle_offset != 0)) t.settle_offset = settle_offset;
    if (given(2)) t.bins.early = stage_early;
    if (given(3)) t.bins.mid = stage_mid;
    if (given(4)) t.margin_safe = margin_safe;
    if (given(5)) t.margin_safe_unitless = margin_safe_unitless;
    using S = Thresholds::BarrierScaleSource;
    if (given(6)) {
      if (barrier_scale == "episode") t.barrier_scale = S::from_episode;
      else if (barrier_scale == "metric") t.barrier_scale = S::metric;
      else if (barrier_scale == "unitless") t.barrier_scale = S::unitless;
      else
        throw failbank::invalid_argument(failbank::ErrorSite{"", "", "--barrier-scale"},
                                         "expected episode, metric or unitless, got '" + barrier_scale + "'");
    }
    t.validate();
    return t;
  }
};

/// A held-out offset as the release's `--folds` takes it: a non-negative decimal integer.
void require_offset(const std::string& field, const std::string& v) {
  if (v.empty() || v.size() > 18 || v.find_first_not_of("0123456789") != std::string::npos)
    throw failbank::invalid_argument(failbank::ErrorSite{"", "", field},
                                     "expected a non-negative integer initial-state offset, got '" + v + "'");
}

/// A fold directory name (offset_0): one plain path component.
void require_fold(const std::string& field, const std::string& v) { failbank::records::require_plain_name(field, v); }

void print_counts(const std::string& label, const BankCounts& c, double quiet_weight) {
  std::printf("%s: %zu records\n", label.c_str(), c.records);
  for (std::size_t i = 0; i < kStages.size(); ++i)
    std::printf("  %-14s %zu\n", std::string(stage_name(kStages[i])).c_str(), c.by_stage[i]);
  std::printf("  triggered      %zu\n  quiet          %zu\n", c.triggered, c.quiet);
  std::printf("  corrected targets      %zu\n  from failed episodes   %zu\n", c.corrected_targets, c.from_failed_episodes);
  std::printf("  triggered weight mass  %.6g\n  weight mass (lambda_q=%g)  %.6g\n", c.triggered_weight_mass, quiet_weight,
              c.weight_mass);
}

BankCounts count_file(const fs::path& file, double quiet_weight) {
  BankCounts total;
  for_each_derived(file, [&](failbank::records::DerivedRecord&& d) {
    const BankCounts c = count_bank(std::span<const failbank::records::DerivedRecord>(&d, 1), quiet_weight);
    total.records += c.records;
    for (std::size_t i = 0; i < c.by_stage.size(); ++i) total.by_stage[i] += c.by_stage[i];
    total.triggered += c.triggered;
    total.quiet += c.quiet;
    total.corrected_targets += c.corrected_targets;
    total.from_failed_episodes += c.from_failed_episodes;
    total.triggered_weight_mass += c.triggered_weight_mass;
    total.weight_mass += c.weight_mass;
  });
  return total;
}

/// `inspect` of an episode store: every episode verified as derive reads it (checksums, lines,
/// blobs); prints the counts and every refusal. False if any episode was refused.
bool inspect_store(const fs::path& root) {
  namespace rec = failbank::records;
  rec::ReaderOptions ro;
  ro.parse_steps = false;  // still parsed (and blobs checked): verify_blobs is on
  rec::StoreReader reader(root, ro);
  std::size_t steps = 0;
  const auto scan = reader.for_each([&](rec::LoadedEpisode&& ep) { steps += static_cast<std::size_t>(ep.manifest.step_count); });
  auto tree = [](const fs::path& dir, std::size_t& files, std::uintmax_t& bytes, std::size_t* temps) {
    std::error_code ec;
    if (!fs::is_directory(dir, ec)) return;
    for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
      if (!it->is_regular_file(ec)) continue;
      if (temps && rec::detail::temp_name_pid(it->path().filename().string()) != 0) {
        ++*temps;
        continue;
      }
      ++files;
      bytes += it->file_size(ec);
    }
  };
  std::size_t ep_files = 0, blob_files = 0, temps = 0, partial = 0;
  std::uintmax_t ep_bytes = 0, blob_bytes = 0;
  tree(reader.layout().episodes(), ep_files, ep_bytes, &temps);
  tree(reader.layout().blobs(), blob_files, blob_bytes, &temps);
  {
    std::error_code ec;
    for (fs::directory_iterator s(reader.layout().partial(), ec), end; !ec && s != end; s.increment(ec))
      for (fs::directory_iterator e(s->path(), ec), end2; !ec && e != end2; e.increment(ec)) ++partial;
  }
  std::printf("%s: episode store\n", root.string().c_str());
  std::printf("  episodes (COMPLETE, verified)  %zu\n", scan.episodes_loaded);
  std::printf("  episodes refused               %zu\n", scan.refusals.size());
  std::printf("  partial (unfinished, ignored)  %zu\n", partial);
  std::printf("  steps                          %zu\n", steps);
  std::printf("  episode bytes                  %ju in %zu files\n", static_cast<std::uintmax_t>(ep_bytes), ep_files);
  std::printf("  blob bytes                     %ju in %zu blobs\n", static_cast<std::uintmax_t>(blob_bytes), blob_files);
  std::printf("  temp files (failbank store gc) %zu\n", temps);
  const std::size_t indexed = reader.committed_ids().size();
  if (indexed > 0 || fs::is_directory(reader.layout().committed()))
    std::printf("  committed/ index entries       %zu (missing folders: %zu)\n", indexed, reader.missing_episodes().size());
  else
    std::printf("  committed/ index               none (written before it existed, or by the release): a deleted "
                "episode folder is not detectable\n");
  for (const auto& r : scan.refusals) std::fprintf(stderr, "refused: %s\n", r.message().c_str());
  return scan.refusals.empty();
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"failbank: derive, merge, admit and inspect FailBank learning-record banks (schema v1)"};
  app.require_subcommand(1);
  std::string command;

  // ---- derive ----
  auto* derive = app.add_subcommand("derive", "Stage 2a: derived records and folds from the COMPLETE episodes");
  std::string derive_store_path, derive_out;
  std::vector<std::string> derive_folds{"0"};
  ThresholdFlags derive_th;
  derive->add_option("store", derive_store_path, "episode store root")->required();
  derive->add_option("--out", derive_out, "write derived/ here instead of into the store");
  derive->add_option("--fold", derive_folds, "held-out initial-state offset (repeatable; default 0)");
  bool derive_no_verify = false, derive_allow_refused = false;
  derive->add_flag("--no-verify-blobs", derive_no_verify,
                   "skip the size + sha256 check of every referenced blob (on by default; for speed on a store "
                   "verified otherwise)");
  derive->add_flag("--allow-refused", derive_allow_refused,
                   "derive the good episodes when some are refused (damaged, unfinished) and list them, as the "
                   "release does (default: fail, naming each refused episode, and publish nothing)");
  bool derive_force = false;
  derive->add_flag("--force", derive_force,
                   "replace an existing output folder that failbank derive did not mark (e.g. written before "
                   "markers existed, or by the release); an output overlapping the store is still refused");
  derive_th.add(derive);

  // ---- merge ----
  auto* merge = app.add_subcommand("merge", "Stage 3: accumulate rounds into a bank (first round wins on record_id)");
  std::string merge_out, merge_fold = "offset_0";
  std::vector<std::string> merge_rounds;
  merge->add_option("--out", merge_out,
                    "bank directory: must not overlap a round; an existing one is replaced only if merge wrote it")
      ->required();
  bool merge_no_verify = false;
  merge->add_flag("--no-verify-blobs", merge_no_verify,
                  "skip hashing the rounds' blobs and checking that every referenced blob and episode exists "
                  "(on by default)");
  merge->add_option("--round", merge_rounds, "TAG=ROOT, in round order (repeatable)")->required();
  bool merge_force = false;
  merge->add_flag("--force", merge_force,
                  "replace an existing --out that failbank merge did not mark (e.g. a bank written before markers "
                  "existed); an --out overlapping a round is still refused");
  bool merge_per_split = false;
  merge->add_option("--fold", merge_fold, "fold directory name");
  merge->add_flag("--per-split-dedup", merge_per_split,
                  "one seen-set per split (default: the release's single set shared by train and validation)");
  bool merge_release = false;
  merge->add_flag("--release-compat", merge_release,
                  "lines spelled as the release's merge_bank.py writes them (json.dumps defaults, bank_round last)");

  // ---- admit ----
  auto* admit = app.add_subcommand("admit", "Stage 2b: gate the train fold (validation passes through)");
  std::string admit_src, admit_dst, admit_fold = "offset_0", admit_mode = "s1s2";
  ThresholdFlags admit_th;
  admit->add_option("src", admit_src, "derived or merged root")->required();
  admit->add_option("dst", admit_dst, "destination root")->required();
  admit->add_option("--fold", admit_fold, "fold directory name");
  admit->add_option("--mode", admit_mode, "s1 | s1s2 (paper) | s1s2nr");
  admit->add_option("--thresholds", admit_th.file, "thresholds JSON (admission reads its identity eps and clip)");
  bool admit_no_verify = false;
  admit->add_flag("--no-verify-blobs", admit_no_verify,
                  "skip checking every referenced blob (size + sha256) and episode of the source (on by default)");
  bool admit_force = false;
  admit->add_flag("--force", admit_force,
                  "replace an existing destination that failbank admit did not mark (e.g. written before markers "
                  "existed); a destination overlapping the source is still refused");
  unsigned admit_threads = 0;
  admit->add_option("--threads", admit_threads,
                    "threads reading the fold in chunks (0 = all cores; the output is the same for any count)");
  bool admit_release = false;
  admit->add_flag("--release-compat", admit_release,
                  "write the fold as the release's build_round_records.py does (json.dumps defaults for every "
                  ".jsonl file, no admission.json)");

  // ---- inspect ----
  auto* inspect = app.add_subcommand("inspect", "counts by stage, triggered/quiet and weight mass");
  std::string inspect_path, inspect_fold = "offset_0";
  double inspect_quiet = 0.0;
  inspect->add_option("path", inspect_path,
                      "a .jsonl file, a fold directory, a root with derived/folds, or an episode store (episodes/)")
      ->required();
  inspect->add_option("--fold", inspect_fold, "fold directory name when PATH is a root");
  inspect->add_option("--quiet-weight", inspect_quiet, "lambda_q for the weight mass");

  // ---- sensitivity ----
  auto* sens = app.add_subcommand("sensitivity", "paper App. E.7.4: rebuild the bank under perturbed thresholds");
  std::string sens_store, sens_heldout = "0", sens_mode = "s1s2";
  ThresholdFlags sens_th;
  sens->add_option("store", sens_store, "episode store root")->required();
  sens->add_option("--heldout", sens_heldout, "held-out offset");
  sens->add_option("--mode", sens_mode, "admission mode");
  bool sens_no_verify = false, sens_allow_refused = false;
  sens->add_flag("--allow-refused", sens_allow_refused, "go on without the refused episodes (default: fail)");
  sens->add_flag("--no-verify-blobs", sens_no_verify, "skip the blob check of every episode (on by default)");
  sens_th.add(sens);

  // ---- controls ----
  auto* controls = app.add_subcommand("controls", "paper App. C.4: SFT0, SHAM, SFTPOS and correction-only banks");
  std::string ctl_src, ctl_dst, ctl_fold = "offset_0";
  std::uint64_t ctl_seed = 17;
  double ctl_quiet = 0.0;
  controls->add_option("src", ctl_src, "admitted root")->required();
  controls->add_option("dst", ctl_dst, "directory for the control banks")->required();
  controls->add_option("--fold", ctl_fold, "fold directory name");
  controls->add_option("--seed", ctl_seed, "SHAM direction seed");
  controls->add_option("--quiet-weight", ctl_quiet, "lambda_q the SFT0/SHAM/SFTPOS banks are trained with");
  bool ctl_force = false;
  controls->add_flag("--force", ctl_force,
                     "replace an existing dst that failbank controls did not mark (e.g. written before markers "
                     "existed); a dst overlapping the source is still refused");

  // ---- calibrate ----
  auto* calib = app.add_subcommand("calibrate",
                                   "propose a risk threshold and stage bins from a store's own statistics (JSON on stdout)");
  std::string calib_store;
  CalibrateOptions calib_opt;
  calib->add_option("store", calib_store, "episode store root")->required();
  calib->add_option("--crossing-fraction", calib_opt.crossing_fraction,
                    "share of the episodes with a risk signal that should cross (default 0.5)");
  calib->add_option("--early-fraction", calib_opt.early_fraction,
                    "early bin = this share of the median crossing row (default 0.5)");
  bool calib_no_verify = false;
  calib->add_flag("--no-verify-blobs", calib_no_verify,
                  "skip the size + sha256 check of every referenced blob (on by default; for speed on a store "
                  "verified otherwise)");
  // ---- export (the bank as a training set for an outside trainer) ----
  auto* exp = app.add_subcommand("export", "the admitted bank as safetensors + .npy for a PyTorch/JAX trainer");
  std::string exp_bank, exp_out, exp_normaliser = "bank";
  failbank::bank::ExportOptions exp_opt;
  exp->add_option("bank", exp_bank, "admitted (or merged) bank root")->required();
  exp->add_option("out", exp_out, "output directory (must not exist)")->required();
  exp->add_option("--fold", exp_opt.fold, "fold directory name");
  exp->add_option("--quiet-weight", exp_opt.quiet_weight, "lambda_q: weight of quiet anchors");
  exp->add_option("--model-dim", exp_opt.model_dim, "D: chunks padded to D action dims (openpi: 32)");
  exp->add_option("--heldout-batch", exp_opt.heldout_batch, "size of the held-out batch V");
  exp->add_option("--heldout-seed", exp_opt.heldout_seed, "seed selecting V");
  exp->add_option("--heldout-file", exp_opt.heldout_file, "reuse a persisted V (heldout_batch.json)");
  exp->add_option("--noise-seed", exp_opt.noise_seed, "seed of V's fixed loss noise, tau and sampling noise");
  exp->add_option("--supervise-first-k", exp_opt.loss.supervise_first_k, "k of the weighted first-k loss");
  exp->add_option("--normaliser", exp_normaliser, "bank (paper Eq. 4) or batch (release)");

  // ---- store gc ----
  auto* store_cmd = app.add_subcommand("store", "episode store maintenance");
  store_cmd->require_subcommand(1);
  auto* gc = store_cmd->add_subcommand(
      "gc", "remove the temp files and work directories of writers that were killed (never a live writer's)");
  std::string gc_root;
  long gc_min_age = 600;
  bool gc_dry = false;
  gc->add_option("store", gc_root, "store (or any output root) to sweep")->required();
  gc->add_option("--min-age", gc_min_age,
                 "seconds since a temp file's last write before it may go (default 600); a file is removed only "
                 "if the pid in its name is not running here AND it is older than this")
      ->check(CLI::NonNegativeNumber);
  gc->add_flag("--dry-run", gc_dry, "list what would be removed, remove nothing");

  // ---- guard (verdict from an outside trainer's outputs on V) ----
  auto* grd = app.add_subcommand("guard", "paper App. E.7: accept/reject a candidate from its and the reference's outputs on V");
  std::string grd_export, grd_cand, grd_ref;
  failbank::update::GuardConfig grd_cfg;
  int grd_k = 1;
  grd->add_option("export", grd_export, "the directory written by `failbank export`")->required();
  grd->add_option("--candidate", grd_cand, "candidate outputs (safetensors: flow_loss [B,H], first_actions [B,D])")->required();
  grd->add_option("--reference", grd_ref, "reference (base) outputs, same format")->required();
  grd->add_option("--flow-ratio-limit", grd_cfg.flow_ratio_limit, "tau_loss");
  grd->add_option("--drift-limit", grd_cfg.drift_limit, "tau_drift");
  grd->add_option("--supervise-first-k", grd_k, "k of the triggered loss on V");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }

  try {
    if (*derive) {
      command = "derive";
      DeriveOptions opt;
      opt.thresholds = derive_th.get();
      for (const auto& f : derive_folds) require_offset("--fold", f);
      opt.heldout_offsets = derive_folds;
      opt.verify_blobs = !derive_no_verify;
      opt.fail_on_refusal = !derive_allow_refused;
      opt.replace_unmarked = derive_force;
      const auto s = derive_store(derive_store_path, opt, derive_out);
      std::printf("derived %zu records from %zu episodes\n", s.records, s.episodes);
      for (const auto& f : s.folds)
        std::printf("  offset_%s: train %zu (triggered %zu), validation %zu\n", f.heldout_offset.c_str(),
                    f.train_records, f.train_triggered, f.validation_records);
      for (const auto& r : s.refusals) std::fprintf(stderr, "refused: %s\n", r.c_str());
      if (s.episodes == 0) throw failbank::format_error("no episode could be derived");
    } else if (*merge) {
      command = "merge";
      std::vector<failbank::bank::RoundSource> rounds;
      for (const auto& r : merge_rounds) {
        const auto eq = r.find('=');
        if (eq == std::string::npos || eq == 0 || eq + 1 == r.size())
          throw failbank::invalid_argument(failbank::ErrorSite{"", "", "--round"}, "expected TAG=ROOT, got '" + r + "'");
        rounds.push_back({r.substr(0, eq), r.substr(eq + 1)});
      }
      require_fold("--fold", merge_fold);
      failbank::bank::MergeOptions mopt;
      mopt.fold = merge_fold;
      mopt.verify_blobs = !merge_no_verify;
      if (merge_per_split) mopt.dedup = failbank::bank::DedupScope::per_split;
      mopt.release_json = merge_release;
      mopt.replace_unmarked = merge_force;
      const auto m = failbank::bank::merge_bank(rounds, merge_out, mopt);
      for (const auto& r : m.rounds)
        std::printf("  round %s: train +%zu (dup %zu), validation +%zu (dup %zu)\n", r.tag.c_str(), r.splits[0].added,
                    r.splits[0].duplicates, r.splits[1].added, r.splits[1].duplicates);
      std::printf("merged %zu rounds into %s: train %zu, validation %zu, blobs %zu\n", rounds.size(), merge_out.c_str(),
                  m.splits[0].records, m.splits[1].records, m.blobs);
    } else if (*admit) {
      command = "admit";
      AdmitConfig cfg;
      cfg.mode = parse_mode(admit_mode);
      if (!admit_th.file.empty()) cfg.thresholds = admit_th.get();
      cfg.thresholds.release_json_types = admit_release;
      cfg.verify_sources = !admit_no_verify;
      cfg.replace_unmarked = admit_force;
      cfg.threads = admit_threads;
      require_fold("--fold", admit_fold);
      const auto s = admit_store(admit_src, admit_dst, admit_fold, cfg);
      std::printf("admitted %zu of %zu train records (mode %s): dropped %zu by stage, %zu failed-episode; %zu "
                  "anchored, %zu real deltas; validation %zu passed through; self-check ok\n",
                  s.stats.kept, s.stats.input, admit_mode.c_str(), s.stats.dropped_stage, s.stats.dropped_failure,
                  s.stats.anchored, s.stats.real_deltas, s.validation_records);
      std::printf("eta buckets of the %zu gated records:", [&] {
        std::size_t n = 0;
        for (auto b : s.stats.eta_buckets) n += b;
        return n;
      }());
      for (std::size_t i = 0; i < kBucketNames.size(); ++i)
        std::printf(" %s %zu", std::string(kBucketNames[i]).c_str(), s.stats.eta_buckets[i]);
      std::printf("\n");
      for (const auto& w : s.warnings) std::fprintf(stderr, "failbank admit: warning: %s\n", w.c_str());
    } else if (*inspect) {
      command = "inspect";
      require_fold("--fold", inspect_fold);
      fs::path p = inspect_path;
      if (!fs::exists(p)) throw failbank::io_error(failbank::ErrorSite{p.string(), "", ""}, "no such file or directory");
      // An episode store (a real episodes/ directory, not a derived root's symlink to one): its
      // counts, then its derived fold if it has one.
      const bool store = fs::is_directory(p / "episodes") && !fs::is_symlink(p / "episodes");
      bool store_ok = true;
      if (store) store_ok = inspect_store(p);
      if (store && !fs::is_directory(p / "derived" / "folds" / inspect_fold)) {
        if (!store_ok) return 1;
      } else if (fs::is_regular_file(p)) {
        print_counts(p.string(), count_file(p, inspect_quiet), inspect_quiet);
      } else {
        if (fs::is_directory(p / "derived" / "folds")) p = p / "derived" / "folds" / inspect_fold;
        bool any = false;
        for (const char* f : {"train.jsonl", "validation.jsonl"})
          if (fs::is_regular_file(p / f)) {
            print_counts((p / f).string(), count_file(p / f, inspect_quiet), inspect_quiet);
            any = true;
          }
        if (!any) throw failbank::io_error(failbank::ErrorSite{p.string(), "", ""}, "no train.jsonl or validation.jsonl here");
        if (!store_ok) return 1;
      }
    } else if (*sens) {
      command = "sensitivity";
      require_offset("--heldout", sens_heldout);
      std::vector<std::string> refusals;
      failbank::records::ReaderOptions ro;
      ro.verify_blobs = !sens_no_verify;
      const auto episodes = load_raw_episodes(sens_store, &refusals, ro);
      for (const auto& r : refusals) std::fprintf(stderr, "refused: %s\n", r.c_str());
      if (!refusals.empty() && !sens_allow_refused)
        throw failbank::format_error(failbank::ErrorSite{sens_store, "", ""},
                                     std::to_string(refusals.size()) + " episode(s) refused (--allow-refused to go on)");
      if (episodes.empty()) throw failbank::format_error("no episode could be loaded from " + sens_store);
      {
        bool any = false;
        for (const auto& e : episodes) any = any || e.outcome.offset == sens_heldout;
        if (!any)
          throw failbank::invalid_argument(failbank::ErrorSite{sens_store, "", "--heldout"},
                                           "no episode has initial-state offset " + sens_heldout +
                                               " (the held-out fold would be empty)");
      }
      const auto rows = threshold_sensitivity(episodes, sens_heldout, parse_mode(sens_mode),
                                              paper_perturbations(sens_th.get()));
      std::fputs(format_sensitivity_table(rows).c_str(), stdout);
    } else if (*calib) {
      command = "calibrate";
      calib_opt.verify_blobs = !calib_no_verify;
      const Calibration c = calibrate(calib_store, calib_opt);
      std::printf("%s\n", calibration_json(c).dump(2).c_str());
      for (const auto& n : c.notes) std::fprintf(stderr, "failbank calibrate: note: %s\n", n.c_str());
      for (const auto& r : c.refusals) std::fprintf(stderr, "refused: %s\n", r.c_str());
    } else if (*controls) {
      command = "controls";
      require_fold("--fold", ctl_fold);
      const auto s = write_controls(ctl_src, ctl_dst, ctl_fold, ctl_seed, ctl_quiet, {}, ctl_force);
      for (const auto& b : s.banks)
        std::printf("  %-16s changed %zu, lambda_q %g -> %s\n", std::string(control_name(b.control)).c_str(), b.changed,
                    b.quiet_weight, (fs::path(ctl_dst) / std::string(control_name(b.control))).string().c_str());
    } else if (*exp) {
      command = "export";
      require_fold("--fold", exp_opt.fold);
      if (exp_normaliser != "bank" && exp_normaliser != "batch")
        throw failbank::invalid_argument(failbank::ErrorSite{"", "", "--normaliser"}, "expected bank or batch");
      exp_opt.loss.normaliser = exp_normaliser == "bank" ? failbank::update::Normaliser::bank : failbank::update::Normaliser::batch;
      const auto s = failbank::bank::export_training_set(exp_bank, exp_out, exp_opt);
      std::printf("exported %zu train records (%zu with w = 0 left out) and V of %zu to %s: H %ld, D %ld, weight mass %.6g\n",
                  s.train_records, s.train_dropped_zero_weight, s.heldout_records, exp_out.c_str(), static_cast<long>(s.horizon),
                  static_cast<long>(s.model_dim), s.bank_weight_mass);
    } else if (*gc) {
      command = "store gc";
      failbank::records::SweepOptions so;
      so.min_age = std::chrono::seconds(gc_min_age);
      so.dry_run = gc_dry;
      const auto r = failbank::records::sweep_store(gc_root, so);
      for (const auto& p : r.removed) std::printf("%s %s\n", gc_dry ? "would remove" : "removed", p.string().c_str());
      std::printf("%s %zu temp entries (%ju bytes); kept %zu of live writers, %zu younger than %ld s; %zu .partial "
                  "episodes (not removed)\n",
                  gc_dry ? "would remove" : "removed", r.removed.size(), static_cast<std::uintmax_t>(r.bytes), r.kept_live,
                  r.kept_young, gc_min_age, r.partial_episodes);
    } else if (*grd) {
      command = "guard";
      failbank::update::WeightedLossConfig lc;
      lc.supervise_first_k = grd_k;
      const auto p = failbank::update::external_guard(grd_export, grd_cand, grd_ref, grd_cfg, lc);
      std::printf("%s\n", failbank::update::guard_point_json(p, grd_cfg).dump(2).c_str());
      return p.accepted ? 0 : 3;  // 3: a clean verdict of "rejected"
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "failbank %s: %s\n", command.c_str(), e.what());
    return 1;
  }
  return 0;
}
