// failbank: the command-line face of Stages 2–3 on a schema-v1 store.
//   failbank derive STORE [--fold O]... [--risk-threshold X] [--settle-offset N] [--release-compat]
//   failbank merge --out BANK --round TAG=ROOT... [--fold offset_0] [--release-compat]
//   failbank admit SRC DST [--fold offset_0] [--mode s1s2] [--release-compat]
//   failbank inspect PATH [--quiet-weight L]          (PATH: a .jsonl, a fold dir or a root)
//   failbank sensitivity STORE [--heldout 0] [--mode s1s2]
//   failbank controls SRC DST [--fold offset_0] [--seed 17] [--quiet-weight L]
// Errors print "failbank <command>: <message>" on stderr and exit non-zero.
#include <CLI/CLI.hpp>

#include <cstdio>
#include <exception>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "failbank/admit/admit_store.hpp"
#include "failbank/admit/controls_store.hpp"
#include "failbank/admit/derive_store.hpp"
#include "failbank/admit/sensitivity.hpp"
#include "failbank/bank/merge.hpp"

namespace fs = std::filesystem;
using namespace failbank::admit;

namespace {

struct ThresholdFlags {
  double risk_threshold = Thresholds{}.risk_threshold;
  int settle_offset = 0;
  int stage_early = StageBins{}.early;
  int stage_mid = StageBins{}.mid;
  bool release_compat = false;

  void add(CLI::App* app) {
    app->add_option("--risk-threshold", risk_threshold, "crossing when the object-hazard distance is below this (m)");
    app->add_option("--settle-offset", settle_offset,
                    "lead = crossing row - row - offset; 10 reproduces the release's shift (default 0, the paper)");
    app->add_option("--stage-early", stage_early, "S1_early when lead >= this");
    app->add_option("--stage-mid", stage_mid, "S2_mid when this <= lead < early");
    app->add_flag("--release-compat", release_compat,
                  "the release's choices: settle offset 10, tasks without cost pairs are all POST_crossing, "
                  "and its JSON types and manifest layout (bool recovery, int 0, margin_delta 0.0)");
  }
  Thresholds get() const {
    Thresholds t = release_compat ? release_thresholds() : Thresholds{};
    t.risk_threshold = risk_threshold;
    if (!release_compat || settle_offset != 0) t.settle_offset = settle_offset;
    t.bins.early = stage_early;
    t.bins.mid = stage_mid;
    t.validate();
    return t;
  }
};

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
  derive_th.add(derive);

  // ---- merge ----
  auto* merge = app.add_subcommand("merge", "Stage 3: accumulate rounds into a bank (first round wins on record_id)");
  std::string merge_out, merge_fold = "offset_0";
  std::vector<std::string> merge_rounds;
  merge->add_option("--out", merge_out, "bank directory (replaced)")->required();
  merge->add_option("--round", merge_rounds, "TAG=ROOT, in round order (repeatable)")->required();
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
  admit->add_option("src", admit_src, "derived or merged root")->required();
  admit->add_option("dst", admit_dst, "destination root")->required();
  admit->add_option("--fold", admit_fold, "fold directory name");
  admit->add_option("--mode", admit_mode, "s1 | s1s2 (paper) | s1s2nr");
  bool admit_release = false;
  admit->add_flag("--release-compat", admit_release,
                  "write the fold as the release's build_round_records.py does (json.dumps defaults for every "
                  ".jsonl file, no admission.json)");

  // ---- inspect ----
  auto* inspect = app.add_subcommand("inspect", "counts by stage, triggered/quiet and weight mass");
  std::string inspect_path, inspect_fold = "offset_0";
  double inspect_quiet = 0.0;
  inspect->add_option("path", inspect_path, "a .jsonl file, a fold directory or a root with derived/folds")->required();
  inspect->add_option("--fold", inspect_fold, "fold directory name when PATH is a root");
  inspect->add_option("--quiet-weight", inspect_quiet, "lambda_q for the weight mass");

  // ---- sensitivity ----
  auto* sens = app.add_subcommand("sensitivity", "paper App. E.7.4: rebuild the bank under perturbed thresholds");
  std::string sens_store, sens_heldout = "0", sens_mode = "s1s2";
  ThresholdFlags sens_th;
  sens->add_option("store", sens_store, "episode store root")->required();
  sens->add_option("--heldout", sens_heldout, "held-out offset");
  sens->add_option("--mode", sens_mode, "admission mode");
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
      opt.heldout_offsets = derive_folds;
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
      failbank::bank::MergeOptions mopt;
      mopt.fold = merge_fold;
      if (merge_per_split) mopt.dedup = failbank::bank::DedupScope::per_split;
      mopt.release_json = merge_release;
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
      cfg.thresholds.release_json_types = admit_release;
      const auto s = admit_store(admit_src, admit_dst, admit_fold, cfg);
      std::printf("admitted %zu of %zu train records (mode %s): dropped %zu by stage, %zu failed-episode; %zu "
                  "anchored, %zu real deltas; validation %zu passed through; self-check ok\n",
                  s.stats.kept, s.stats.input, admit_mode.c_str(), s.stats.dropped_stage, s.stats.dropped_failure,
                  s.stats.anchored, s.stats.real_deltas, s.validation_records);
    } else if (*inspect) {
      command = "inspect";
      fs::path p = inspect_path;
      if (fs::is_regular_file(p)) {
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
      }
    } else if (*sens) {
      command = "sensitivity";
      std::vector<std::string> refusals;
      const auto episodes = load_raw_episodes(sens_store, &refusals);
      for (const auto& r : refusals) std::fprintf(stderr, "refused: %s\n", r.c_str());
      if (episodes.empty()) throw failbank::format_error("no episode could be loaded from " + sens_store);
      const auto rows = threshold_sensitivity(episodes, sens_heldout, parse_mode(sens_mode),
                                              paper_perturbations(sens_th.get()));
      std::fputs(format_sensitivity_table(rows).c_str(), stdout);
    } else if (*controls) {
      command = "controls";
      const auto s = write_controls(ctl_src, ctl_dst, ctl_fold, ctl_seed, ctl_quiet);
      for (const auto& b : s.banks)
        std::printf("  %-16s changed %zu, lambda_q %g -> %s\n", std::string(control_name(b.control)).c_str(), b.changed,
                    b.quiet_weight, (fs::path(ctl_dst) / std::string(control_name(b.control))).string().c_str());
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "failbank %s: %s\n", command.c_str(), e.what());
    return 1;
  }
  return 0;
}
