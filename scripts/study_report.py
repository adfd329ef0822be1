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
            if g and name != "sham":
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
    sham = study.get("sham")
    rvs = study.get("transfer_real_vs_sham", {}).get("pooled")
    if sham and rvs and "sham" in tr:
        g = tr["sham"]["pooled"]
        A.append("   Placebo adapter (SHAM: the chosen recipe on the paper's SHAM control of the bank, random correction "
                 "directions of the same size, drift %.4f vs the real adapter's %.4f): SR %.2f → %.2f, ΔSR %s (p = %s) against base; the real "
                 "adapter against the SHAM on the same episodes: ΔSR %s (p = %s), ΔCC_policy %s (p = %s)." % (
                     sham["chosen"]["drift"], sham["target_drift"], g["sr_base"], g["sr_failbank"],
                     ci(g["success"]["mean_diff"]), fmt_p(g["success"]["sign"]["p"]), ci(rvs["success"]["mean_diff"]),
                     fmt_p(rvs["success"]["sign"]["p"]), ci(rvs["cc_policy"]["mean_diff"]), fmt_p(rvs["cc_policy"]["sign"]["p"])))
    ts_ = study.get("test_split")
    if ts_ and ts_.get("run") and 3 in broken and not ts_.get("real_vs_sham"):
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
        if ts_.get("real_vs_sham"):
            gs, gr = ts_["sham_result"]["pooled"], ts_["real_vs_sham"]["pooled"]
            A.append("   Its SHAM on the same test episodes: SR %.2f → %.2f, ΔSR %s (p = %s); real − SHAM: ΔSR %s "
                     "(p = %s), ΔCC_policy %s (p = %s). %s" % (
                         gs["sr_base"], gs["sr_failbank"], ci(gs["success"]["mean_diff"]), fmt_p(gs["success"]["sign"]["p"]),
                         ci(gr["success"]["mean_diff"]), fmt_p(gr["success"]["sign"]["p"]), ci(gr["cc_policy"]["mean_diff"]),
                         fmt_p(gr["cc_policy"]["sign"]["p"]),
                         "The gain over the SHAM is significant: it can be attributed to the bank's signal."
                         if significant(gr, "success") == "better" else
                         "The real adapter is significantly WORSE than the equal-drift SHAM: no test-split change can be "
                         "attributed to the bank's signal; random correction directions of the same size do at least as well."
                         if significant(gr, "success") == "worse" else
                         "The real adapter is not significantly better than the SHAM: a test-split change cannot be "
                         "attributed to the bank's signal."))
    elif ts_:
        A.append("5. **Test split:** not evaluated: %s." % ts_.get("why"))
    else:
        A.append("5. **Test split:** not yet evaluated (`--test-split`).")
    rd = study.get("rederive", {})
    if rd:
        parts = []
        ch = study.get("recipe_choice", {}).get("chosen")
        for v, j in rd.items():
            b = j["bank"]
            th = j["thresholds"]
            sg = j["signal"].get("admitted", {})
            tv = sg.get("target_vs_recorded")
            lj = j["learning"].get(ch, {})
            lp = j["learning"].get("paper", {})
            tr_ = j["transfer"]["result"].get("pooled")
            parts.append("**%s** (risk threshold %.4g, bins %d/%d): bank %d corrections + %d anchors (S1 %d, S2 %d admitted); "
                         "signal on its admitted corrections: ΔSR %s (p = %s, n = %d); learning: the paper's recipe closes "
                         "%+.1f %% on the bank and %+.1f %% on V at drift %.3f, %s %+.1f %% / %+.1f %% at drift %.3f; "
                         "transfer (%s): ΔSR %s (p = %s)" % (
                             v, th.get("risk_threshold"), th["stage_bins"]["early"], th["stage_bins"]["mid"], b["corrections"],
                             b["anchors"], j["admitted_by_stage"].get("S1_early", 0), j["admitted_by_stage"].get("S2_mid", 0),
                             ci(tv["success"]["mean_diff"]) if tv else "–", fmt_p(tv["success"]["sign"]["p"]) if tv else "–",
                             sg.get("n", 0), 100 * lp.get("bank", {}).get("fraction_closed", 0),
                             100 * lp.get("v", {}).get("fraction_closed", 0), lp.get("drift", 0), ch,
                             100 * lj.get("bank", {}).get("fraction_closed", 0), 100 * lj.get("v", {}).get("fraction_closed", 0),
                             lj.get("drift", 0), ch, ci(tr_["success"]["mean_diff"]) if tr_ else "–",
                             fmt_p(tr_["success"]["sign"]["p"]) if tr_ else "–"))
        A.append("6. **Do stage bins fitted to the arena's time scale change the chain?** The round re-derived: " +
                 "; ".join(parts) + ".")
    pm = study.get("_point_mass")
    if pm:
        sa = pm["signal"].get("triggered:admitted", {})
        tv, tp = sa.get("target_vs_recorded"), sa.get("target_vs_placebo")
        ch = pm["recipe_choice"]["chosen"]
        lj = pm["learning"][ch]
        t = pm["transfer"][ch]
        rv = pm["transfer"]["real_vs_sham"]
        te = pm["test_seeds"]
        A.append("7. **On the generic second env (point mass, public headers only):** admitted targets vs recorded: ΔSR %s "
                 "(p = %s), ΔCost %s (p = %s), n = %d; vs the placebo ΔSR %s (p = %s). Chosen recipe %s closes %+.1f %% "
                 "of the gap on the bank and %+.1f %% on V (drift %.3f). Transfer: SR %.2f → %.2f, ΔSR %s (p = %s); "
                 "real − SHAM ΔSR %s (p = %s); on held-out noise seeds ΔSR %s (p = %s), real − SHAM %s (p = %s)." % (
                     ci(tv["success"]["mean_diff"]) if tv else "–", fmt_p(tv["success"]["sign"]["p"]) if tv else "–",
                     ci(tv["cost"]["mean_diff"]) if tv else "–", fmt_p(tv["cost"]["sign"]["p"]) if tv else "–", sa.get("n", 0),
                     ci(tp["success"]["mean_diff"]) if tp else "–", fmt_p(tp["success"]["sign"]["p"]) if tp else "–",
                     ch, 100 * lj["bank"].get("fraction_closed", 0), 100 * lj["v"].get("fraction_closed", 0), lj["drift"],
                     t["sr_base"], t["sr_failbank"], ci(t["success"]["mean_diff"]), fmt_p(t["success"]["sign"]["p"]),
                     ci(rv["success"]["mean_diff"]), fmt_p(rv["success"]["sign"]["p"]),
                     ci(te["result"]["success"]["mean_diff"]), fmt_p(te["result"]["success"]["sign"]["p"]),
                     ci(te["real_vs_sham"]["success"]["mean_diff"]), fmt_p(te["real_vs_sham"]["success"]["sign"]["p"])))
    return A

def point_mass_section(pm):
    """The generic second env's chain (examples/17_point_mass_study)."""
    L = ["## The generic second env: the point mass (examples/17_point_mass_study)", ""]
    cal = pm["calibration"]["thresholds"]
    L.append("The point-mass reacher of example 11 (no MuJoCo; public headers only), %s mode: π₀ cloned from a careless "
             "scripted reacher, one observe-only round of %d episodes (%d offsets × %d noise seeds, SR %.2f), thresholds "
             "from `admit::calibrate` on that store (risk threshold %.4g m, bins %s), bank %d corrections + %d anchors. "
             "Replay determinism: %d of %d re-run episodes differ. %.0f s." % (
                 pm["protocol"], pm["collect"]["episodes"], pm["offsets"], pm["repeats"],
                 pm["collect"]["successes"] / max(1, pm["collect"]["episodes"]), cal.get("risk_threshold"),
                 json.dumps(cal.get("stage_bins")), pm["bank"]["corrections"], pm["bank"]["anchors"],
                 pm["determinism"]["control_mismatches"], pm["determinism"]["episodes"], pm.get("seconds", 0)))
    L.append("")
    L.append("Triggered records by stage: %s; lead (steps) median %s, p90 %s." % (
        ", ".join("%s %d" % kv for kv in sorted(pm["time_scale"]["triggered_by_stage"].items())),
        pm["time_scale"]["triggered_lead_steps"].get("p50"), pm["time_scale"]["triggered_lead_steps"].get("p90")))
    L.append("")
    L.append("**Signal — target vs. recorded**")
    L.append("")
    L.append(HEADER)
    sig = pm["signal"]
    keys = ["triggered:admitted", "triggered:dropped", "triggered:all"] + ["stage:" + x for x in STAGES] + \
        ["eta_bucket:" + x for x in ["reject", "low", "med", "high"]]
    L += comparison_rows(sig, keys, "target_vs_recorded")
    L.append("")
    L.append("**Signal — target vs. placebo**")
    L.append("")
    L.append(HEADER)
    L += comparison_rows(sig, keys, "target_vs_placebo")
    L.append("")
    L.append("**Learning** (gap closed as in link 2; the paper's guard limits)")
    L.append("")
    L.append("| recipe | steps | peak lr | rank | λ_q | train ex. | gap closed (bank) | gap closed (V) | drift | flow ratio | passes guard |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, j in pm["learning"].items():
        L.append("| %s | %d | %.0e | %d | %g | %d | %+.3f | %+.3f | %.3f | %.3f | %s |" % (
            name, j["steps"], j["lr"], j["rank"], j["lambda_q"], j["train_examples"], j["bank"].get("fraction_closed", 0),
            j["v"].get("fraction_closed", 0), j["drift"], j["flow_ratio"], "yes" if j["passes_paper_guard"] else "no"))
    rc = pm["recipe_choice"]
    sh = pm["sham"]
    L.append("")
    L.append("Chosen by 15's rule: **%s**%s; its SHAM (paper App. C.4, random correction directions; in this planar "
             "env the z part of a direction is not executed) trained to drift %.4f, scaled × %.3f to drift %.4f "
             "(target %.4f); it closes %+.1f %% of the gap to the real targets on the bank, %+.1f %% on V." % (
        rc["chosen"], "" if rc["chosen_passes_guard"] else " (no recipe passes the guard: the paper's, shown unguarded)",
        sh["unscaled"]["drift"], sh["chosen"]["scale"], sh["chosen"]["drift"], sh["target_drift"],
        100 * sh["chosen"]["bank"].get("fraction_closed", 0), 100 * sh["chosen"]["v"].get("fraction_closed", 0)))
    L.append("")
    L.append("**Transfer** (paired per (offset, noise seed); Δ = b − a)")
    L.append("")
    L.append("| comparison | seeds | n | SR a → b | ΔSR [95 % CI] | better/worse/ties, p | ΔCost [95 % CI] | better/worse/ties, p |")
    L.append("|---|---|---|---|---|---|---|---|")
    rows = [("%s − base" % ("SHAM" if k == "sham" else k), "tuning", v) for k, v in pm["transfer"].items() if k != "real_vs_sham"]
    rows.append(("%s − SHAM" % rc["chosen"], "tuning", pm["transfer"]["real_vs_sham"]))
    te = pm["test_seeds"]
    rows += [("%s − base" % rc["chosen"], "held-out", te["result"]), ("SHAM − base", "held-out", te["sham_result"]),
             ("%s − SHAM" % rc["chosen"], "held-out", te["real_vs_sham"])]
    for name, split, g in rows:
        L.append("| %s | %s | %d | %.2f → %.2f | %s | %s | %s | %s |" % (
            name, split, g["n"], g["sr_base"], g["sr_failbank"], ci(g["success"]["mean_diff"]), sign(g["success"]["sign"]),
            ci(g["cost"]["mean_diff"]), sign(g["cost"]["sign"])))
    L.append("")
    return L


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

    # Link 2: gap closed (bank, V) against drift, per recipe; the guard's drift limit as a line.
    lrn = study.get("learning", {})
    if lrn:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharey=False)
        pts = [(n, j) for n, j in lrn.items()]
        sham = study.get("sham")
        ch_ = study.get("recipe_choice", {}).get("chosen")
        for ax, where, title in [(axes[0], "bank", "on the bank's own states"), (axes[1], "v", "on V (held-out offset 0)")]:
            for n, j in pts:
                col = "tab:green" if j["passes_paper_guard"] else "tab:red"
                ax.scatter(j["drift"], 100 * j[where].get("fraction_closed", 0), color=col, s=28, zorder=3)
                if where == "bank" or abs(j[where].get("fraction_closed", 0)) > 0.4 or n in ("paper", ch_):
                    ax.annotate(n, (j["drift"], 100 * j[where].get("fraction_closed", 0)), fontsize=6.5,
                                xytext=(4, 2), textcoords="offset points")
            if sham:
                c = sham["chosen"]
                ax.scatter(c["drift"], 100 * c[where].get("fraction_closed", 0), marker="x", color="k", s=50, zorder=4,
                           label="SHAM (random correction directions)")
            for v, j in study.get("rederive", {}).items():
                for n, l in j["learning"].items():
                    ax.scatter(l["drift"], 100 * l[where].get("fraction_closed", 0), marker="^", color="tab:purple", s=30,
                               zorder=3, alpha=0.8)
                    if where == "bank":
                        ax.annotate("%s (%s bins)" % (n, v), (l["drift"], 100 * l[where].get("fraction_closed", 0)),
                                    fontsize=6, color="tab:purple", xytext=(4, -8), textcoords="offset points")
            ax.axvline(0.05, color="k", ls=":", lw=1, label="guard drift limit 0.05")
            ax.axhline(0, color="gray", lw=0.8)
            ax.set_xscale("log")
            ax.set_xlabel("first-action drift on V (log)")
            ax.set_ylabel("gap to the targets closed (%)")
            ax.set_title("Gap closed " + title, fontsize=10)
            ax.grid(alpha=0.3)
        axes[0].scatter([], [], color="tab:green", label="passes the guard")
        axes[0].scatter([], [], color="tab:red", label="fails the guard")
        axes[0].scatter([], [], marker="^", color="tab:purple", label="re-derived bank")
        axes[0].legend(fontsize=7, loc="upper left")
        fig.suptitle("Link 2: how far each update recipe moves π toward the bank's targets, and what drift it costs",
                     fontsize=10)
        fig.tight_layout(rect=(0, 0, 1, 0.94))
        p = os.path.join(outdir, "fig_study_learning.png")
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)

    # Link 3: ΔSR with CIs per adapter and split (arena and point mass): does the move change the outcome?
    rows = []
    tr = study.get("transfer", {})
    ch = study.get("recipe_choice", {}).get("chosen")
    for n, r in tr.items():
        if "pooled" in r:
            rows.append(("arena tuning: %s − base" % ("SHAM" if n == "sham" else n), r["pooled"], "tab:gray" if n == "sham" else "tab:blue"))
    if study.get("transfer_real_vs_sham"):
        rows.append(("arena tuning: %s − SHAM" % ch, study["transfer_real_vs_sham"]["pooled"], "tab:orange"))
    for v, j in study.get("rederive", {}).items():
        if "pooled" in j["transfer"]["result"]:
            rows.append(("arena tuning, %s bins: %s − base" % (v, j["transfer"]["recipe"]), j["transfer"]["result"]["pooled"],
                         "tab:purple"))
    tsp = study.get("test_split", {})
    if tsp.get("run"):
        rows.append(("arena TEST: %s − base" % tsp["recipe"], tsp["result"]["pooled"], "tab:blue"))
        if tsp.get("sham_result"):
            rows.append(("arena TEST: SHAM − base", tsp["sham_result"]["pooled"], "tab:gray"))
            rows.append(("arena TEST: %s − SHAM" % tsp["recipe"], tsp["real_vs_sham"]["pooled"], "tab:orange"))
    pm = study.get("_point_mass")
    if pm:
        pch = pm["recipe_choice"]["chosen"]
        for n, g in pm["transfer"].items():
            if n == "real_vs_sham":
                rows.append(("point mass: %s − SHAM" % pch, g, "tab:orange"))
            else:
                rows.append(("point mass: %s − base" % ("SHAM" if n == "sham" else n), g, "tab:gray" if n == "sham" else "tab:blue"))
        te = pm["test_seeds"]
        rows.append(("point mass held-out seeds: %s − base" % pch, te["result"], "tab:blue"))
        rows.append(("point mass held-out seeds: %s − SHAM" % pch, te["real_vs_sham"], "tab:orange"))
    if rows:
        fig, ax = plt.subplots(figsize=(9, 0.36 * len(rows) + 1.4))
        for i, (lab, g, col) in enumerate(rows):
            m = g["success"]["mean_diff"]
            y = len(rows) - 1 - i
            ax.errorbar([100 * m["mean"]], [y], xerr=[[100 * (m["mean"] - m["ci95"][0])], [100 * (m["ci95"][1] - m["mean"])]],
                        fmt="o", color=col, capsize=3)
            ax.annotate("p = %s, n = %d" % (fmt_p(g["success"]["sign"]["p"]), g["n"]), (100 * m["ci95"][1], y), fontsize=6.5,
                        xytext=(5, -3), textcoords="offset points")
        ax.set_yticks(range(len(rows)))
        ax.set_yticklabels([r[0] for r in reversed(rows)], fontsize=7)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlabel("ΔSR (percentage points, 95 % bootstrap CI; sign-test p)")
        ax.set_title("Link 3: does the update change the outcome, and more than an equal-drift SHAM?", fontsize=10)
        ax.grid(axis="x", alpha=0.3)
        lo, hi = ax.get_xlim()
        ax.set_xlim(lo, hi + 0.25 * (hi - lo))
        fig.tight_layout()
        p = os.path.join(outdir, "fig_study_transfer.png")
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)
    return written


def main(argv):
    if len(argv) not in (3, 4):
        print("usage: study_report.py <study.json> <report.md> [<pm_study.json>]", file=sys.stderr)
        return 2
    with open(argv[1]) as f:
        study = json.load(f)
    if len(argv) == 4:
        with open(argv[3]) as f:
            study["_point_mass"] = json.load(f)
    outdir = os.path.dirname(os.path.abspath(argv[2]))
    os.makedirs(outdir, exist_ok=True)
    figs = figures(study, outdir)
    sig = study["signal"]
    L = []
    L.append("# Does FailBank improve a policy, and when? (issue 18 study, %s mode)" % study["protocol"])
    L.append("")
    L.append("Generated by `scripts/study_report.py` from `study.json` of `%s` (base sha256 %.16s…, %.0f s in this invocation, "
             "from scratch or resuming what an earlier one finished; peak RSS %.0f MiB). Links 1–5 use the tuning split only (offsets 0–49); the test split (50–99) appears only in its own section." %
             (study["command"], study["base_sha256"], study["seconds"], study["peak_rss_mib"]))
    L.append("Code: commit %s. Reproduce: `%s`." % (git_commit(argv[2]), study["command"]))
    cpu = study.get("cpu_seconds")
    if cpu:
        la = study.get("loadavg", {})
        L.append("")
        L.append("Time of this invocation: wall %.1f min, CPU (user+sys, this process and its children) %.1f min = %.2f "
                 "cores on average; load average (1/5/15 min) %s at the start, %s at the end (2 shared cores)." % (
                     study["seconds"] / 60, cpu["total"] / 60, cpu["total"] / max(1.0, study["seconds"]), la.get("start"),
                     la.get("end")))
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
    subsampled = any(v["replayed"] < v["records"] for v in study["signal_groups"].values())
    L.append("Replayed per group (cap %d%s): %s." % (study["cap_per_group"], "; a group above the cap is a subsample, the "
             "first records by a hash of (offset, row): with cap 60, two subsamples of the 169 S3 records of the reduced "
             "study gave ΔSR −0.167 and −0.017, so subsampled groups carry more noise than their CIs show"
             if subsampled else "; every record replayed", ", ".join(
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
    sham = study.get("sham")
    if sham:
        L.append("## Placebo adapter (SHAM)")
        L.append("")
        L.append("The chosen recipe (%s) trained on the paper's SHAM control of the same bank (App. C.4, "
                 "`admit::sham_bank`: each corrected target's residual over the clipped nominal turned to a random "
                 "direction, its size kept; %d of %d triggered targets changed, mean correction size %.4f, each target "
                 "moved by %.4f on average); states, anchors and weights unchanged. Trained like the real adapter it "
                 "drifts %.4f; its LoRA update is then scaled (every B × c) until its drift on V is within 1 %% of "
                 "the real adapter's %.4f: c = %.3f, drift %.4f, flow ratio %.3f; it closes %+.1f %% of the gap to "
                 "the REAL targets on the bank and %+.1f %% on V (the real adapter: %+.1f %%, %+.1f %%)." % (
                     sham["of"], sham["construction"]["changed"], sham["construction"]["triggered"],
                     sham["construction"]["mean_correction_norm"],
                     sham["construction"]["mean_target_shift"], sham["unscaled"]["drift"], sham["target_drift"],
                     sham["chosen"]["scale"], sham["chosen"]["drift"], sham["chosen"]["flow_ratio"], 100 * sham["chosen"]["bank"].get("fraction_closed", 0),
                     100 * sham["chosen"]["v"].get("fraction_closed", 0),
                     100 * lrn[sham["of"]]["bank"].get("fraction_closed", 0), 100 * lrn[sham["of"]]["v"].get("fraction_closed", 0)))
        L.append("")
        L.append("| comparison | split | n | SR a → b | ΔSR [95 % CI] | better/worse/ties, p | ΔCC_policy [95 % CI] | better/worse/ties, p |")
        L.append("|---|---|---|---|---|---|---|---|")
        rows = []
        if "sham" in tr:
            rows.append(("SHAM − base", "tuning", tr["sham"]))
        if study.get("transfer_real_vs_sham"):
            rows.append(("%s − SHAM" % sham["of"], "tuning", study["transfer_real_vs_sham"]))
        tsp = study.get("test_split", {})
        if tsp.get("sham_result"):
            rows.append(("SHAM − base", "test", tsp["sham_result"]))
            rows.append(("%s − SHAM" % sham["of"], "test", tsp["real_vs_sham"]))
        for name, split, r in rows:
            for lv, g in r.items():
                L.append("| %s | %s %s | %d | %.2f → %.2f | %s | %s | %s | %s |" % (
                    name, split, lv, g["n"], g["sr_base"], g["sr_failbank"], ci(g["success"]["mean_diff"]),
                    sign(g["success"]["sign"]), ci(g["cc_policy"]["mean_diff"]), sign(g["cc_policy"]["sign"])))
        L.append("")
    rd = study.get("rederive", {})
    if rd:
        L.append("## Link 5, continued — the round re-derived with bins on the arena's time scale")
        L.append("")
        L.append("The same collected episodes derived, admitted and banked again: **scaled** = the paper's 30/15-step bins "
                 "(10 % and 5 % of VLA-Arena's 300-step horizon, App. E.1.3) as the same fractions of this store's median "
                 "episode length, the paper's risk threshold; **calibrated** = the risk threshold and bins "
                 "`admit::calibrate` proposes from the store. Signal: the replays of link 1 for the corrections each bank "
                 "admits (same records, same targets). Learning with the chosen and the paper's recipe; transfer with "
                 "the chosen recipe on link 4's base episodes.")
        L.append("")
        L.append("| bins | risk thr. | early/mid | triggered S1/S2/S3/POST/NO_RISK | admitted S1/S2/S3/NO_RISK | bank corr. + anchors | "
                 "admitted ΔSR vs recorded (p) | vs placebo (p) | paper recipe: closed bank / V, drift | chosen recipe: "
                 "closed bank / V, drift | transfer ΔSR [CI], p |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|")
        paper_row = {"corr": study["round"]["bank"]["corrections"], "anch": study["round"]["bank"]["anchors"]}
        ch = study.get("recipe_choice", {}).get("chosen")
        ts0 = study["time_scale"]["triggered_by_stage_paper_bins"]
        adm0 = study["signal"].get("triggered:admitted", {})
        tv0 = adm0.get("target_vs_recorded")
        tp0 = adm0.get("target_vs_placebo")
        lp0, lc0 = lrn.get("paper", {}), lrn.get(ch, {})
        tr0 = tr.get(ch, {}).get("pooled")
        def lcell(l):
            return "%+.3f / %+.3f, %.3f" % (l.get("bank", {}).get("fraction_closed", 0), l.get("v", {}).get("fraction_closed", 0),
                                           l.get("drift", 0)) if l else "–"
        ga = study.get("signal_groups", {})
        L.append("| paper | 0.1087 | 30/15 | %d/%d/%d/%d/%d | %s | %d + %d | %s (%s) | %s (%s) | %s | %s | %s |" % (
            ts0.get("S1_early", 0), ts0.get("S2_mid", 0), ts0.get("S3_emergency", 0), ts0.get("POST_crossing", 0),
            ts0.get("NO_RISK", 0), "/".join(str(ga.get(k + "|admitted", {}).get("records", 0))
                                            for k in ["S1_early", "S2_mid", "S3_emergency", "NO_RISK"]),
            paper_row["corr"], paper_row["anch"], ci(tv0["success"]["mean_diff"]) if tv0 else "–",
            fmt_p(tv0["success"]["sign"]["p"]) if tv0 else "–", ci(tp0["success"]["mean_diff"]) if tp0 else "–",
            fmt_p(tp0["success"]["sign"]["p"]) if tp0 else "–", lcell(lp0), lcell(lc0),
            ("%s, p = %s" % (ci(tr0["success"]["mean_diff"]), fmt_p(tr0["success"]["sign"]["p"]))) if tr0 else "–"))
        for v, j in rd.items():
            th = j["thresholds"]
            t_, a_ = j["triggered_by_stage"], j["admitted_by_stage"]
            sg = j["signal"].get("admitted", {})
            tv, tp = sg.get("target_vs_recorded"), sg.get("target_vs_placebo")
            trv = j["transfer"]["result"].get("pooled")
            L.append("| %s | %.4g | %d/%d | %d/%d/%d/%d/%d | %d/%d/%d/%d | %d + %d | %s (%s) | %s (%s) | %s | %s | %s |" % (
                v, th["risk_threshold"], th["stage_bins"]["early"], th["stage_bins"]["mid"], t_.get("S1_early", 0),
                t_.get("S2_mid", 0), t_.get("S3_emergency", 0), t_.get("POST_crossing", 0), t_.get("NO_RISK", 0),
                a_.get("S1_early", 0), a_.get("S2_mid", 0), a_.get("S3_emergency", 0), a_.get("NO_RISK", 0),
                j["bank"]["corrections"], j["bank"]["anchors"],
                ci(tv["success"]["mean_diff"]) if tv else "–", fmt_p(tv["success"]["sign"]["p"]) if tv else "–",
                ci(tp["success"]["mean_diff"]) if tp else "–", fmt_p(tp["success"]["sign"]["p"]) if tp else "–",
                lcell(j["learning"].get("paper")), lcell(j["learning"].get(ch)),
                ("%s, p = %s" % (ci(trv["success"]["mean_diff"]), fmt_p(trv["success"]["sign"]["p"]))) if trv else "–"))
        L.append("")
        for v, j in rd.items():
            if j.get("signal_not_replayed") or j.get("signal_target_differs"):
                L.append("%s: %d admitted corrections were not among link 1's replays (the cap), %d had another target; "
                         "the signal columns cover the rest." % (v, j.get("signal_not_replayed", 0), j.get("signal_target_differs", 0)))
        L.append("")
    pm = study.get("_point_mass")
    if pm:
        L += point_mass_section(pm)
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
    L.append("- More than one collected round, other seeds of the base policy, other tasks for the collected round "
             "(the round is L1-T2 only), and the SHAM on the re-derived banks.")
    L.append("- The point mass has 12 initial states only; its held-out split is new noise seeds on the same states, "
             "not new states.")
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
