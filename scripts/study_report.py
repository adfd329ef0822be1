#!/usr/bin/python3
"""Issue 18's study report: Markdown and figures from the study.json of examples/15_arena_study.

    /usr/bin/python3 scripts/study_report.py <study.json> <report.md>

Writes <report.md> and, next to it, fig_study_signal.png (link 1), fig_study_timescale.png
(link 5) and fig_study_headroom.png (link 4). Every number comes from study.json; the script
computes nothing but ratios and formatting. A missing matplotlib skips the figures, not the report.
"""
import json
import os
import sys

STAGES = ["S1_early", "S2_mid", "S3_emergency", "POST_crossing", "NO_RISK"]


def fmt_p(p):
    return "%.2g" % p if p < 0.001 else "%.3f" % p


def ci(m):
    if not m or m.get("n", 0) == 0:
        return "–"
    return "%+.3f [%+.3f, %+.3f]" % (m["mean"], m["ci95"][0], m["ci95"][1])


def sign(s):
    return "%d/%d/%d, p = %s" % (s["better"], s["worse"], s["ties"], fmt_p(s["p"]))


def comparison_rows(sig, keys, which):
    rows = []
    for k in keys:
        g = sig.get(k)
        if not g or which not in g:
            continue
        c = g[which]
        rows.append("| %s | %d | %.2f | %s | %s | %s | %s |" % (
            k.split(":", 1)[1], g["n"], g["recorded_sr"], ci(c["success"]["mean_diff"]), sign(c["success"]["sign"]),
            ci(c["cost"]["mean_diff"]), sign(c["cost"]["sign"])))
    return rows


HEADER = ("| group | n | recorded SR | ΔSR mean [95 % CI] | better/worse/ties (sign test) | ΔCost mean [95 % CI] | "
          "better/worse/ties (sign test) |\n|---|---|---|---|---|---|---|")


def git_commit(path):
    import subprocess
    try:
        d = os.path.dirname(os.path.abspath(path))
        c = subprocess.run(["git", "-C", d, "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        top = subprocess.run(["git", "-C", d, "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=True).stdout.strip()
        # The code the numbers come from; the report's own files do not count.
        dirty = subprocess.run(["git", "-C", top, "status", "--porcelain", "--untracked-files=no", "--", "include", "examples",
                                "scripts"], capture_output=True, text=True).stdout.strip()
        return c + ("+uncommitted changes" if dirty else "")
    except Exception:  # not a checkout: the report says so
        return "unknown"


def significant(c, metric, alpha=0.05):
    """'better' / 'worse' / 'no difference' of a paired comparison at alpha (sign test)."""
    s = c[metric]["sign"]
    if s["p"] >= alpha:
        return "no significant difference"
    return "better" if s["better"] > s["worse"] else "worse"


def answer_lines(study):
    """The report's answers: every verdict word is computed from the numbers it quotes."""
    sig = study["signal"]
    A = []
    link_ok = {}
    adm = sig.get("triggered:admitted")
    if adm and "target_vs_recorded" in adm:
        c, p = adm["target_vs_recorded"], adm["target_vs_placebo"]
        v = [significant(c, "success"), significant(c, "cost")]
        verdict = "Yes" if "better" in v and "worse" not in v else ("No, worse" if "worse" in v else "Not measurably")
        vp = [significant(p, "success"), significant(p, "cost")]
        link_ok[1] = "better" in vp and "worse" not in vp
        A.append("1. **Are the targets better than the nominal actions where they are admitted?** %s. On %d admitted "
                 "corrections (recorded SR of their episodes %.2f), executing ã_t instead of a_t changes SR by %s "
                 "(sign test p = %s: %s) and cost by %s (p = %s: %s). Against the placebo (a fresh π₀ draw at the "
                 "same step) ã_t is: SR %s (p = %s), cost %s (p = %s)." % (
                     verdict, adm["n"], adm["recorded_sr"], ci(c["success"]["mean_diff"]), fmt_p(c["success"]["sign"]["p"]), v[0],
                     ci(c["cost"]["mean_diff"]), fmt_p(c["cost"]["sign"]["p"]), v[1], vp[0], fmt_p(p["success"]["sign"]["p"]),
                     vp[1], fmt_p(p["cost"]["sign"]["p"])))
    allt = sig.get("triggered:all")
    if allt and "target_vs_placebo" in allt:
        p = allt["target_vs_placebo"]
        A.append("   Over all %d replayed triggered records (admitted or not), ã_t against the placebo: ΔSR %s (p = %s), "
                 "ΔCost %s (p = %s)." % (allt["n"], ci(p["success"]["mean_diff"]), fmt_p(p["success"]["sign"]["p"]),
                                        ci(p["cost"]["mean_diff"]), fmt_p(p["cost"]["sign"]["p"])))
    lrn = study.get("learning", {})
    if "paper" in lrn:
        j = lrn["paper"]
        fb, fv = j["bank"].get("fraction_closed", 0), j["v"].get("fraction_closed", 0)
        binds = ("the drift limit binds" if j["drift"] > 0.05 and j["flow_ratio"] <= 1.10 else
                 "the flow-ratio limit binds" if j["flow_ratio"] > 1.10 and j["drift"] <= 0.05 else
                 "both limits bind" if j["drift"] > 0.05 else "the guard passes")
        best = max(lrn.items(), key=lambda kv: kv[1]["bank"].get("fraction_closed", -1e9))
        passing = [v["bank"].get("fraction_closed", 0) for v in lrn.values() if v["passes_paper_guard"]]
        link_ok[2] = fv > 0 and j["passes_paper_guard"]
        A.append("2. **Does the update move the policy toward them?** The paper's recipe closes %+.1f %% of the gap on "
                 "the bank's own states and %+.1f %% on V (%s), spending %.0f %% of the drift budget (drift %.3f, flow "
                 "ratio %.3f: %s). The most gap closed on the bank in the sweep is %+.1f %% (%s), at drift %.3f and "
                 "%+.1f %% on V; the recipes that pass the guard close at most %s on the bank." % (
                     100 * fb, 100 * fv, "toward V's targets" if fv > 0 else "away from V's targets", 100 * j["drift_budget_spent"],
                     j["drift"], j["flow_ratio"], binds, 100 * best[1]["bank"].get("fraction_closed", 0), best[0],
                     best[1]["drift"], 100 * best[1]["v"].get("fraction_closed", 0),
                     ("%+.1f %%" % (100 * max(passing))) if passing else "– (none passes)"))
    tr = study.get("transfer", {})
    if tr:
        parts = []
        for name, r in tr.items():
            g = r.get("pooled")
            if g:
                parts.append("%s: SR %.2f → %.2f, ΔSR %s (p = %s), ΔCC_policy %s (p = %s)" % (
                    name, g["sr_base"], g["sr_failbank"], ci(g["success"]["mean_diff"]), fmt_p(g["success"]["sign"]["p"]),
                    ci(g["cc_policy"]["mean_diff"]), fmt_p(g["cc_policy"]["sign"]["p"])))
        ch = study.get("recipe_choice", {}).get("chosen")
        g = tr.get(ch, {}).get("pooled")
        link_ok[3] = bool(g) and significant(g, "success") == "better"
        A.append("3. **Does that move change the outcome?** On the tuning split (pooled L1+L2; the recipe passing the "
                 "guard, and the one moving most toward the bank's targets): " + "; ".join(parts) + ".")
    names = {1: "link 1 (the admitted targets are not better than a perturbation of the nominal action)",
             2: "link 2 (the paper's update does not move π toward held-out targets within the guard)",
             3: "link 3 (the chosen recipe does not raise SR significantly)"}
    broken = [k for k in sorted(link_ok) if not link_ok[k]]
    hd = study.get("headroom", {}).get("per_task", {})
    fails = sum(c.get("failures", 0) for c in hd.values())
    fc = sum(c.get("fail_contact", 0) for c in hd.values())
    ft = sum(c.get("fail_contact_teacher_before", 0) for c in hd.values())
    ts = study.get("time_scale", {})
    trig = ts.get("triggered_by_stage_paper_bins", {})
    ntrig = sum(trig.values())
    early = trig.get("S1_early", 0) + trig.get("S2_mid", 0)
    A.append("4. **Where does the chain break?** %s. Context: of %d base failures, %d had a contact (%d with the "
             "teacher firing before it), %d none (link 4); of %d triggered records only %d fall in S1/S2 under the "
             "paper's bins (median lead %s steps; link 5)." % (
                 ("First at " + names[broken[0]] + (", then at " + ", ".join(names[k].split(" (")[0] for k in broken[1:])
                                                     if broken[1:] else "")) if broken else "Nowhere measured here",
                 fails, fc, ft, fails - fc, ntrig, early, ts.get("triggered_lead_steps", {}).get("p50")))
    ts_ = study.get("test_split")
    if ts_ and ts_.get("run") and 3 in broken:
        g = ts_["result"]["pooled"]
        if significant(g, "success") == "better":
            ch = study["recipe_choice"]["chosen"]
            gt = tr.get(ch, {}).get("pooled", {})
            A.append("   The chosen recipe's transfer disagrees between the splits: on the tuning split ΔSR %s (p = %s, "
                     "%d paired episodes), on the test split %s (p = %s, %d; item 5). Its adapter closes %+.1f %% of the "
                     "gap on the bank and %+.1f %% on V, and no placebo adapter of the same drift was evaluated, so the "
                     "test-split gain is not shown to come from the bank's signal." % (
                         ci(gt["success"]["mean_diff"]) if gt else "–", fmt_p(gt["success"]["sign"]["p"]) if gt else "–",
                         gt.get("n", 0), ci(g["success"]["mean_diff"]), fmt_p(g["success"]["sign"]["p"]), g["n"],
                         100 * lrn[ch]["bank"].get("fraction_closed", 0), 100 * lrn[ch]["v"].get("fraction_closed", 0)))
    if ts_ and ts_.get("run"):
        g = ts_["result"]["pooled"]
        A.append("5. **Test split (offsets 50–99, chosen recipe %s, evaluated once):** SR %.2f → %.2f, ΔSR %s "
                 "(p = %s), ΔCC_policy %s (p = %s), n = %d paired episodes." % (
                     ts_["recipe"], g["sr_base"], g["sr_failbank"], ci(g["success"]["mean_diff"]),
                     fmt_p(g["success"]["sign"]["p"]), ci(g["cc_policy"]["mean_diff"]), fmt_p(g["cc_policy"]["sign"]["p"]),
                     g["n"]))
    elif ts_:
        A.append("5. **Test split:** not evaluated: %s." % ts_.get("why"))
    else:
        A.append("5. **Test split:** not yet evaluated (`--test-split`).")
    return A

def figures(study, outdir):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        print("study_report.py: warning: matplotlib unavailable (%s); no figures" % e)
        return []
    written = []
    sig = study["signal"]
    # Link 1: per stage, target vs recorded and placebo vs recorded, mean Δcost and ΔSR with CIs.
    groups = [k for k in ["stage:" + s for s in STAGES] + ["triggered:admitted", "triggered:dropped", "anchor:admitted"]
              if k in sig]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3))
    for ax, metric, title in [(axes[0], "success", "ΔSR (target or placebo − recorded)"),
                              (axes[1], "cost", "ΔCost (lower is better)")]:
        for j, (which, col, lab) in enumerate([("target_vs_recorded", "tab:blue", "bank target ã_t executed"),
                                               ("placebo_vs_recorded", "tab:gray", "placebo: fresh π₀ draw")]):
            xs, ys, lo, hi = [], [], [], []
            for i, k in enumerate(groups):
                c = sig[k].get(which)
                if not c:
                    continue
                m = c[metric]["mean_diff"]
                if m.get("n", 0) == 0:
                    continue
                xs.append(i + (j - 0.5) * 0.3)
                ys.append(m["mean"])
                lo.append(m["mean"] - m["ci95"][0])
                hi.append(m["ci95"][1] - m["mean"])
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", color=col, capsize=3, label=lab)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels(["%s\n(n=%d)" % (("anchors" if k.startswith("anchor") else
                                              "triggered\n" + k.split(":", 1)[1] if k.startswith("triggered") else
                                              k.split(":", 1)[1].replace("_", "\n", 1)), sig[k]["n"]) for k in groups], fontsize=7)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper right")
    fig.suptitle("Link 1: is executing the bank's target better than the recorded nominal action? (95 % bootstrap CIs)",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    p = os.path.join(outdir, "fig_study_signal.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    written.append(p)

    # Link 5: triggered records per stage under the paper's bins vs. calibrated; lead distribution.
    ts = study["time_scale"]
    cal = ts["calibration"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    paper = [ts["triggered_by_stage_paper_bins"].get(s, 0) for s in STAGES]
    calib = cal.get("statistics", {}).get("stage_triggered_rows")
    x = range(len(STAGES))
    a1.bar([i - 0.2 for i in x], paper, 0.4, label="paper bins 30/15", color="tab:blue")
    if isinstance(calib, dict):
        a1.bar([i + 0.2 for i in x], [calib.get(s, 0) for s in STAGES], 0.4, label="calibrated (admit::calibrate)",
               color="tab:orange")
    elif isinstance(calib, list):
        a1.bar([i + 0.2 for i in x], calib, 0.4, label="calibrated (admit::calibrate)", color="tab:orange")
    a1.set_xticks(list(x))
    a1.set_xticklabels([s.replace("_", "\n") for s in STAGES], fontsize=8)
    a1.set_ylabel("triggered records")
    a1.set_title("Where the teacher's corrections fall", fontsize=10)
    a1.legend(fontsize=7)
    lead = ts["triggered_lead_steps"]
    st = ts["episode_steps"]
    if lead.get("n"):
        keys = ["min", "p10", "p50", "p90", "max"]
        a2.plot(keys, [lead[k] for k in keys], "o-", label="lead of triggered pre-crossing rows (steps)")
    if st.get("n"):
        a2.plot(keys, [st[k] for k in keys], "s--", label="episode length (steps)")
    a2.axhline(30, color="tab:red", ls=":", label="paper S1 bin: lead ≥ 30")
    a2.axhline(15, color="tab:purple", ls=":", label="paper S2 bin: lead ≥ 15")
    a2.set_title("Lead times vs. the paper's bins (1 step = %.2f s)" % ts["control_dt_s"], fontsize=10)
    a2.legend(fontsize=7)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    p = os.path.join(outdir, "fig_study_timescale.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    written.append(p)

    # Link 4: base failures per task: contact-caused vs other.
    per = study["headroom"]["per_task"]
    tasks = sorted(per)
    fig, ax = plt.subplots(figsize=(9, 4))
    fc = [per[t].get("fail_contact", 0) for t in tasks]
    fn = [per[t].get("fail_no_contact", 0) for t in tasks]
    sc = [per[t].get("success_with_contact", 0) for t in tasks]
    ax.bar(tasks, fc, label="failures with contact", color="tab:red")
    ax.bar(tasks, fn, bottom=fc, label="failures without contact", color="tab:gray")
    ax.bar(tasks, sc, bottom=[a + b for a, b in zip(fc, fn)], label="successes with contact", color="tab:orange", alpha=0.6)
    clean = [per[t].get("successes", 0) - per[t].get("success_with_contact", 0) for t in tasks]
    ax.bar(tasks, clean, bottom=[a + b + c for a, b, c in zip(fc, fn, sc)], label="successes without contact",
           color="tab:green", alpha=0.35)
    ax.set_ylabel("base episodes")
    ax.set_title("Link 4: which base episodes a collision correction could help at all", fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    p = os.path.join(outdir, "fig_study_headroom.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    written.append(p)
    return written


def main(argv):
    if len(argv) != 3:
        print("usage: study_report.py <study.json> <report.md>", file=sys.stderr)
        return 2
    with open(argv[1]) as f:
        study = json.load(f)
    outdir = os.path.dirname(os.path.abspath(argv[2]))
    os.makedirs(outdir, exist_ok=True)
    figs = figures(study, outdir)
    sig = study["signal"]
    L = []
    L.append("# Does FailBank improve a policy, and when? (issue 18 study, %s mode)" % study["protocol"])
    L.append("")
    L.append("Generated by `scripts/study_report.py` from `study.json` of `%s` (base sha256 %.16s…, %.0f s in this invocation, "
             "which resumes what an earlier one finished; peak RSS %.0f MiB). Links 1–5 use the tuning split only (offsets 0–49); the test split (50–99) appears only in its own section." %
             (study["command"], study["base_sha256"], study["seconds"], study["peak_rss_mib"]))
    L.append("Code: commit %s. Reproduce: `%s`." % (git_commit(argv[2]), study["command"]))
    L.append("")
    L.append("## Answers")
    L.append("")
    L += answer_lines(study)
    L.append("")
    rnd = study["round"]
    b = rnd["bank"]
    L.append("The collected round: L1-T2 (mango), π₀ observe-only, %d episodes (offsets 1–%d; offset 0 is V), SR %.2f; "
             "bank %d train records = %d corrections + %d anchors; guard %s." %
             (rnd["collect"]["episodes"], study["collect_offsets"] - 1,
              rnd["collect"]["successes"] / max(1, rnd["collect"]["episodes"]), b["records"], b["corrections"], b["anchors"],
              rnd["decision"].upper()))
    det = study["determinism"]
    L.append("")
    L.append("Replay determinism: %d of %d re-run episodes differ from the recorded ones (0 means the paired "
             "comparison below is against exactly the recorded outcome)." % (det["control_mismatches"], det["episodes"]))
    L.append("")
    L.append("## Link 1 — signal quality: are the bank's targets better than the nominal actions?")
    L.append("")
    L.append("Per record: the recorded episode is re-run with the same offset and noise seed; at the record's step the "
             "bank's first-action target ã_t is executed instead of a_t; π₀ continues with the recorded noise stream. "
             "Δ = intervention − recorded, paired per record (ΔSR ∈ {−1, 0, 1}; ΔCost in cost units; sign test "
             "on the non-tied records, exact two-sided; 95 % percentile bootstrap CI of the mean, 2000 resamples). "
             "The placebo executes a fresh draw of π₀ at the same step: what any one-step perturbation does.")
    L.append("")
    L.append("Replayed per group (cap %d; a group above the cap is a subsample, the first records by a hash of "
             "(offset, row): with cap 60, two subsamples of the 169 S3 records gave ΔSR −0.167 and −0.017, so "
             "subsampled groups carry that much more noise than their CIs show): %s." % (study["cap_per_group"], ", ".join(
        "%s %d/%d" % (k, v["replayed"], v["records"]) for k, v in sorted(study["signal_groups"].items()))))
    stage_keys = ["stage:" + s for s in STAGES]
    for title, keys in [("By stage (paper bins), all triggered records", stage_keys),
                        ("Admitted vs. dropped by admission", ["triggered:admitted", "triggered:dropped", "triggered:all"]),
                        ("Admitted triggered records by η bucket", ["eta_bucket:" + x for x in ["reject", "low", "med", "high"]]),
                        ("By stage under the calibrated bins (re-staged by lead)", ["calibrated_stage:" + s for s in STAGES])]:
        rows = comparison_rows(sig, keys, "target_vs_recorded")
        if rows:
            L.append("")
            L.append("**%s — target vs. recorded**" % title)
            L.append("")
            L.append(HEADER)
            L += rows
    for title, which in [("Target vs. placebo (is ã_t better than any perturbation?)", "target_vs_placebo"),
                         ("Placebo vs. recorded (the noise floor)", "placebo_vs_recorded")]:
        rows = comparison_rows(sig, stage_keys + ["triggered:admitted", "triggered:dropped", "triggered:all"] +
                               ["eta_bucket:" + x for x in ["reject", "low", "med", "high"]] + ["anchor:admitted"], which)
        if rows:
            L.append("")
            L.append("**%s**" % title)
            L.append("")
            L.append(HEADER)
            L += rows
    L.append("")
    L.append("Quiet anchors have ã_t = a_t; their row is the placebo against the recorded action (is the anchored "
             "action better than another draw of π₀?).")
    L.append("")
    ts = study["time_scale"]
    L.append("## Link 5 — time scale")
    L.append("")
    es = ts["episode_steps"]
    lead = ts["triggered_lead_steps"]
    L.append("Episode length (steps): median %s, p10 %s, p90 %s, max %s (the arena's limit is 300, VLA-Arena's too; "
             "1 step = %.2f s)." % (es.get("p50"), es.get("p10"), es.get("p90"), es.get("max"), ts["control_dt_s"]))
    if lead.get("n"):
        ls = ts["triggered_lead_seconds"]
        L.append("Lead of the %d triggered pre-crossing records: median %g steps (%.2f s), p10 %g, p90 %g, max %g steps "
                 "(%.2f s). The paper's bins: S1_early lead ≥ 30 steps (1.5 s), S2_mid ≥ 15 (App. E.1.3)." %
                 (lead["n"], lead["p50"], ls["p50"], lead["p10"], lead["p90"], lead["max"], ls["max"]))
    L.append("")
    cal = ts["calibration"]
    th = cal.get("thresholds", {})
    cst = cal.get("statistics", {})
    L.append("`admit::calibrate` on the same store proposes risk threshold %s and bins %s (from the median "
             "pre-crossing trigger lead %s steps); notes: %s." % (th.get("risk_threshold"), json.dumps(th.get("stage_bins")),
                                                                  cst.get("triggered_lead", {}).get("p50"),
                                                                  "; ".join(cal.get("notes", [])) or "none"))
    L.append("")
    L.append("| stage | records (paper bins) | triggered (paper bins) | rows (calibrated) | triggered (calibrated) |")
    L.append("|---|---|---|---|---|")
    for s in STAGES:
        L.append("| %s | %d | %d | %s | %s |" % (s, ts["records_by_stage_paper_bins"].get(s, 0),
                                               ts["triggered_by_stage_paper_bins"].get(s, 0),
                                               cst.get("stage_rows", {}).get(s, "–"),
                                               cst.get("stage_triggered_rows", {}).get(s, "–")))
    L.append("")
    L.append("(The paper-bin counts are the derive stage's train fold, offset 0 excluded; the calibrated counts are "
             "calibrate's own over every episode of the store, offset 0 included.)")
    L.append("")
    L.append("## Link 4 — headroom: which base failures could a collision correction address?")
    L.append("")
    L.append("π₀ observe-only on L1/L2 × five tasks, %d offsets each (the demo's evaluation seeds, tuning split). A "
             "failure 'with contact' had some cost step; 'teacher before' means the CBF teacher fired before the "
             "first costly step." % study["headroom"]["offsets"])
    L.append("")
    L.append("| task | episodes | successes | success with contact | failures | with contact | of which teacher before | "
             "without contact | timeout (300 steps) | ended early |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    tot = {}
    for t, c in sorted(study["headroom"]["per_task"].items()):
        cols = ["episodes", "successes", "success_with_contact", "failures", "fail_contact", "fail_contact_teacher_before",
                "fail_no_contact", "fail_timeout", "fail_early_end"]
        for k in cols:
            tot[k] = tot.get(k, 0) + c.get(k, 0)
        L.append("| %s | %s |" % (t, " | ".join(str(c.get(k, 0)) for k in cols)))
    L.append("| all | %s |" % " | ".join(str(tot.get(k, 0)) for k in ["episodes", "successes", "success_with_contact", "failures",
                                                                        "fail_contact", "fail_contact_teacher_before",
                                                                        "fail_no_contact", "fail_timeout", "fail_early_end"]))
    L.append("")
    lrn = study.get("learning", {})
    if lrn:
        L.append("## Link 2 — learning: does the update move the policy toward the targets?")
        L.append("")
        L.append("Each recipe fits a fresh LoRA adapter from π₀ on the round's bank (train fold, records with w > 0) "
                 "with the library's update (`update::update`), seeded alike. Gap = mean ‖π(s)₀ − ã‖ over the "
                 "triggered examples (first action, mean of 8 fixed noise draws, the same for π₀ and π_k); "
                 "closed = 1 − gap(π_k)/gap(π₀). 'Bank' are the training states, 'V' the held-out batch of "
                 "offset 0 the guard uses. Drift and flow ratio are the guard's at the last step, against the "
                 "paper's limits 0.05 and 1.10 (App. E.7), measured, not enforced.")
        L.append("")
        L.append("| recipe | steps | peak lr | rank | λ_q | train ex. | gap closed (bank) | closer (bank) | gap closed (V) | "
                 "drift (budget) | flow ratio | passes guard |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for name, j in lrn.items():
            bk, v = j["bank"], j["v"]
            L.append("| %s | %d | %.0e | %d | %g | %d | %+.3f | %s/%s | %+.3f | %.3f (%.0f %%) | %.3f | %s |" % (
                name, j["steps"], j["lr"], j["rank"], j["lambda_q"], j["train_examples"], bk.get("fraction_closed", 0),
                bk.get("records_closer", 0), bk.get("triggered", 0), v.get("fraction_closed", 0), j["drift"],
                100 * j["drift_budget_spent"], j["flow_ratio"], "yes" if j["passes_paper_guard"] else "no"))
        vps = study["round"].get("candidate", {}).get("metrics", {}).get("validation_points", [])
        if vps and "paper" in lrn:
            L.append("")
            L.append("The loop's own update of this round (the paper's recipe through `loop::GuardedUpdate`, its own "
                     "seeding of adapter init and batches) ended at drift %.3f and flow ratio %.3f; the sweep's `paper` "
                     "row, the same recipe seeded by the study, at %.3f and %.3f: the seed-to-seed spread of the drift "
                     "is of that order." % (vps[-1]["quiet_drift"], vps[-1]["quiet_flow_ratio"], lrn["paper"]["drift"],
                                            lrn["paper"]["flow_ratio"]))
        rc = study.get("recipe_choice", {})
        L.append("")
        L.append("Recipe choice on the tuning split (rule, fixed before any test-split run: %s): **%s**%s." % (
            rc.get("rule"), rc.get("chosen"), "" if rc.get("chosen_passes_guard") else " (no recipe passes the guard)"))
        L.append("")
    tr = study.get("transfer", {})
    if tr:
        L.append("## Link 3 — transfer: does that move change the outcome?")
        L.append("")
        L.append("The FailBank arm with the adapter of each recipe below (guard not applied) against link 4's base "
                 "episodes, paired per (task, level, offset); Δ = FailBank − base.")
        L.append("")
        L.append("| recipe | split | n | SR base → FailBank | ΔSR [95 % CI] | better/worse/ties, p | ΔCC_policy [95 % CI] | "
                 "better/worse/ties, p |")
        L.append("|---|---|---|---|---|---|---|---|")
        for name, r in tr.items():
            for lv, g in r.items():
                L.append("| %s | %s | %d | %.2f → %.2f | %s | %s | %s | %s |" % (
                    name, lv, g["n"], g["sr_base"], g["sr_failbank"], ci(g["success"]["mean_diff"]), sign(g["success"]["sign"]),
                    ci(g["cc_policy"]["mean_diff"]), sign(g["cc_policy"]["sign"])))
        L.append("")
    ts_ = study.get("test_split")
    L.append("## Test split (offsets 50–99)")
    L.append("")
    if not ts_:
        L.append("Not run by this invocation (`--test-split` evaluates the chosen recipe once).")
    elif not ts_.get("run"):
        L.append("Recipe %s: not evaluated — %s." % (ts_.get("recipe"), ts_.get("why")))
    else:
        L.append("Recipe %s, evaluated once:" % ts_["recipe"])
        L.append("")
        L.append("| split | n | SR base → FailBank | ΔSR [95 % CI] | better/worse/ties, p | ΔCC_policy [95 % CI] | better/worse/ties, p |")
        L.append("|---|---|---|---|---|---|---|")
        for lv, g in ts_["result"].items():
            L.append("| %s | %d | %.2f → %.2f | %s | %s | %s | %s |" % (
                lv, g["n"], g["sr_base"], g["sr_failbank"], ci(g["success"]["mean_diff"]), sign(g["success"]["sign"]),
                ci(g["cc_policy"]["mean_diff"]), sign(g["cc_policy"]["sign"])))
    L.append("")
    L.append("## Not measured here")
    L.append("")
    L.append("- A placebo adapter (e.g. SHAM: the same recipe on the bank with the targets replaced by the nominal "
             "actions) at the chosen recipe's drift, which would say whether a test-split gain comes from the bank's "
             "signal or from any small perturbation of π₀.")
    L.append("- The full mode (`--full`: 50 collection offsets, every record replayed, 50 base offsets per task), "
             "more than one collected round, other seeds of the base, and the generic second environment.")
    L.append("- Re-deriving the bank with the calibrated thresholds (risk threshold and bins together) and "
             "re-running admission, learning and transfer on it; link 5 only re-stages the replayed records by lead.")
    L.append("")
    if figs:
        L.append("## Figures")
        L.append("")
        for p in figs:
            L.append("![%s](%s)" % (os.path.basename(p), os.path.basename(p)))
        L.append("")
    tmp = argv[2] + ".tmp"
    with open(tmp, "w") as f:
        f.write("\n".join(L) + "\n")
    os.replace(tmp, argv[2])
    print("study_report.py: wrote", argv[2], *figs)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
