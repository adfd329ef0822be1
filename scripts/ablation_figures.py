#!/usr/bin/python3
"""Figures of the loop ablations, rendered from their results files (matplotlib, Debian's
python3-matplotlib; run with /usr/bin/python3).

    /usr/bin/python3 scripts/ablation_figures.py <results dir> [<results dir> ...]

For each directory:
  collection_ablation.json (examples/09_collection_ablation) ->
      figures/collection_outcomes.png: (a) the paired outcome matrix (rows observe-only, columns
      in-loop), (b) failure records of each bank by the paired outcome of their initial state,
      (c) S1_early records before admission (paper Fig. learning-signal-ablation (a)-(b), App.
      Fig. collection-analysis);
  rounds.json (examples/10_rounds) ->
      figures/round_curve.png: bank size and guard flow ratio per round, SR and CC_policy per
      round relative to Base on every evaluated task, and the SR-CC_policy operating point path
      (paper Fig. rounds).
"""
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PAIRED = ["both_succeed", "only_observe_only", "only_in_loop", "both_fail"]
PAIRED_LABEL = {
    "both_succeed": "both succeed",
    "only_observe_only": "shield-induced failure",
    "only_in_loop": "rescued by steering",
    "both_fail": "both fail",
}


def collection_figure(res, out_png):
    m = res["outcome_matrix"]
    c = m["counts"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    ax = axes[0]
    grid = [[c["both_succeed"], c["only_observe_only"]], [c["only_in_loop"], c["both_fail"]]]
    ax.imshow(grid, cmap="Blues", vmin=0, vmax=max(1, max(max(r) for r in grid)))
    for i in range(2):
        for j in range(2):
            ax.text(j, i, str(grid[i][j]), ha="center", va="center", fontsize=16,
                    color="white" if grid[i][j] > 0.6 * max(1, max(max(r) for r in grid)) else "black")
    ax.set_xticks([0, 1], ["in-loop success", "in-loop failure"])
    ax.set_yticks([0, 1], ["observe-only\nsuccess", "observe-only\nfailure"])
    p = m["discordant_test"]["p"]
    ax.set_title("(a) paired outcomes, %d offsets\nsign test on discordant p = %.3g" % (m["offsets"], p))

    ax = axes[1]
    modes = ["observe_only", "in_loop"]
    bottoms = [0, 0]
    colors = {"both_succeed": "#9ecae1", "only_observe_only": "#de2d26", "only_in_loop": "#31a354", "both_fail": "#636363"}
    for cls in PAIRED:
        vals = []
        for mode in modes:
            prov = res["modes"][mode]["provenance"]
            # failure records: records of failed episodes; a state's class says whether this mode failed there
            failed_here = (cls in ("only_in_loop", "both_fail")) if mode == "observe_only" else (cls in ("only_observe_only", "both_fail"))
            vals.append(prov["by_paired_outcome"][cls]["records"] if failed_here else 0)
        ax.bar(modes, vals, bottom=bottoms, color=colors[cls], label=PAIRED_LABEL[cls])
        bottoms = [b + v for b, v in zip(bottoms, vals)]
    for i, b in enumerate(bottoms):
        ax.text(i, b, str(b), ha="center", va="bottom")
    ax.set_ylabel("admitted records from failed episodes")
    ax.set_title("(b) failure records by paired outcome")
    ax.legend(fontsize=8)

    ax = axes[2]
    s1 = [res["modes"][mode]["derived_train_by_stage"]["S1_early"] for mode in modes]
    adm = [res["modes"][mode]["provenance"]["by_episode_outcome"]["failed"]["by_stage"]["S1_early"]["records"]
           + res["modes"][mode]["provenance"]["by_episode_outcome"]["successful"]["by_stage"]["S1_early"]["records"]
           for mode in modes]
    x = range(len(modes))
    ax.bar([i - 0.2 for i in x], s1, width=0.4, label="before admission", color="#756bb1")
    ax.bar([i + 0.2 for i in x], adm, width=0.4, label="admitted", color="#bcbddc")
    ax.set_xticks(list(x), modes)
    ax.set_ylabel("S1_early (pre-contact) records")
    ax.set_title("(c) early pre-contact records")
    ax.legend(fontsize=8)
    fig.suptitle("Observe-only vs shield-in-loop collection on %s (%s protocol)"
                 % (res["collection"]["task"], res["protocol"]))
    fig.tight_layout()
    fig.savefig(out_png, dpi=130)
    plt.close(fig)


def rounds_figure(res, out_png):
    rows = res["rounds"]
    ks = [r["round"] for r in rows]
    curve = res["evaluation"]["curve"]
    tasks = list(res["evaluation"]["base"].keys())
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.2))
    ax = axes[0]
    ax.bar(ks, [r["bank"]["records"] for r in rows], color="#9ecae1", label="bank train records")
    ax.set_xlabel("round")
    ax.set_ylabel("train records")
    ax2 = ax.twinx()
    fr = [r["guard"]["flow_ratio"] if r["guard"]["flow_ratio"] is not None else float("nan") for r in rows]
    ax2.plot(ks, fr, "o-", color="#de2d26", label="flow-loss ratio")
    for k, r, f in zip(ks, rows, fr):
        ax2.annotate("acc" if r["guard"]["accepted"] else "rej", (k, f), textcoords="offset points", xytext=(0, 6),
                     ha="center", fontsize=8)
    ax2.axhline(1.10, ls="--", color="#de2d26", lw=0.8)
    ax2.set_ylabel("guard flow-loss ratio (limit 1.10)")
    ax.set_title("bank size and guard per round")
    for idx, (metric, label) in enumerate([("sr", "SR (%)"), ("cc_policy", "CC_policy")]):
        ax = axes[1 + idx]
        for t in tasks:
            pts = sorted([p for p in curve if p["task"] == t], key=lambda p: p["round"])
            base = res["evaluation"]["base"][t][metric]
            scale = 100.0 if metric == "sr" else 1.0
            xs = [0] + [p["round"] for p in pts]
            ys = [base * scale] + [p[metric] * scale for p in pts]
            line, = ax.plot(xs, ys, "o-", label=t)
            ax.axhline(base * scale, ls=":", color=line.get_color(), lw=0.8)
        ax.set_xticks([0] + ks, ["Base"] + ["R%d" % k for k in ks])
        ax.set_ylabel(label)
        ax.set_title(label + " per round (dotted: Base)")
        ax.legend(fontsize=8)
    ax = axes[3]
    for t in tasks:
        pts = sorted([p for p in curve if p["task"] == t], key=lambda p: p["round"])
        b = res["evaluation"]["base"][t]
        xs = [0.0] + [p["delta_cc_policy"] for p in pts]
        ys = [0.0] + [100.0 * p["delta_sr"] for p in pts]
        line, = ax.plot(xs, ys, "o-", label=t)
        for p, x, y in zip(pts, xs[1:], ys[1:]):
            ax.annotate("R%d" % p["round"], (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        del b
    ax.axhline(0, color="k", lw=0.6)
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel("ΔCC_policy vs Base (left is better)")
    ax.set_ylabel("ΔSR vs Base (pp, up is better)")
    ax.set_title("operating point relative to Base")
    ax.legend(fontsize=8)
    fig.suptitle("Accumulated rounds, collected on %s (%s protocol)" % (res["collection"]["task"], res["protocol"]))
    fig.tight_layout()
    fig.savefig(out_png, dpi=130)
    plt.close(fig)


def main(argv):
    if len(argv) < 2:
        print(__doc__)
        return 2
    done = 0
    for d in argv[1:]:
        figs = os.path.join(d, "figures")
        for name, fn, png in [("collection_ablation.json", collection_figure, "collection_outcomes.png"),
                              ("rounds.json", rounds_figure, "round_curve.png")]:
            path = os.path.join(d, name)
            if not os.path.exists(path):
                continue
            os.makedirs(figs, exist_ok=True)
            with open(path) as f:
                res = json.load(f)
            out = os.path.join(figs, png)
            fn(res, out)
            print("figure:", out)
            done += 1
    if done == 0:
        print("no collection_ablation.json or rounds.json in", argv[1:], file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
