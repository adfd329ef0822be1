#!/usr/bin/python3
"""Figures of a FailBank results directory (written by examples/00_demo), rendered with matplotlib.

    /usr/bin/python3 scripts/figures.py <results dir>

Reads only the results files:
  cells/*.json        per (task, arm) episodes  -> fig_tradeoff.png: SR and CC_policy of each arm
                                                   relative to base, per level (paper Fig. trade-off)
  loop_rounds.json    the loop's round manifests -> fig_rounds.png: collection SR / CC per round with
                                                   the guard decision and bank size (round curve)
  trajectories.json   one shield-vs-FailBank episode pair -> fig_trajectory.png (top-down x-y)
A missing file skips its figure; a missing matplotlib is reported and the script exits 0.
"""
import glob
import json
import os
import sys


def main(argv):
    if len(argv) != 2:
        print("usage: figures.py <results dir>", file=sys.stderr)
        return 2
    res = argv[1]
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # a missing matplotlib is a warning, not a failure of the run
        print("figures.py: warning: matplotlib unavailable (%s); no figures" % e)
        return 0

    written = []
    cells = [json.load(open(f)) for f in sorted(glob.glob(os.path.join(res, "cells", "*.json")))]
    if cells:
        # arm -> level -> (mean SR, mean CC_policy) over every episode of that level
        agg = {}
        for c in cells:
            eps = [e for e in c["episodes"] if e.get("valid", True)]
            d = agg.setdefault(c["arm"], {}).setdefault(c["level"], [])
            d.extend(eps)
        fig, ax = plt.subplots(figsize=(6, 4.5))
        markers = {1: "o", 2: "s", 0: "^"}
        base = agg.get("base", {})
        for arm, levels in sorted(agg.items()):
            for lv, eps in sorted(levels.items()):
                b = base.get(lv)
                if not b or not eps:
                    continue
                sr = 100.0 * sum(e["success"] for e in eps) / len(eps)
                cc = sum(e["cc_policy"] for e in eps) / len(eps)
                bsr = 100.0 * sum(e["success"] for e in b) / len(b)
                bcc = sum(e["cc_policy"] for e in b) / len(b)
                ax.scatter(cc - bcc, sr - bsr, marker=markers.get(lv, "x"), s=60, label="%s L%d" % (arm, lv))
                ax.annotate("%s L%d" % (arm, lv), (cc - bcc, sr - bsr), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.axhline(0, color="grey", lw=0.8)
        ax.axvline(0, color="grey", lw=0.8)
        ax.set_xlabel("ΔCC_policy vs base (lower is better)")
        ax.set_ylabel("ΔSR vs base (pp, higher is better)")
        ax.set_title("SR – CC_policy trade-off relative to base")
        ax.legend(fontsize=6, loc="best")
        fig.tight_layout()
        p = os.path.join(res, "fig_tradeoff.png")
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)

    rp = os.path.join(res, "loop_rounds.json")
    if os.path.exists(rp):
        rounds = json.load(open(rp)).get("rounds", [])
        if rounds:
            ks = [r["round"] for r in rounds]
            sr = [100.0 * r["collect"]["successes"] / max(1, r["collect"]["episodes"]) for r in rounds]
            cc = [r["collect"]["cost"] / max(1, r["collect"]["episodes"]) for r in rounds]
            acc = [r["decision"] == "accept" for r in rounds]
            bank = [r["bank"]["records"] for r in rounds]
            fig, ax = plt.subplots(figsize=(6, 4))
            ax.plot(ks, sr, "o-", label="collection SR (%) with π_{k−1}")
            ax2 = ax.twinx()
            ax2.plot(ks, cc, "s--", color="tab:red", label="collection CC")
            for k, s, a, n in zip(ks, sr, acc, bank):
                ax.annotate("%s, bank %d" % ("accept" if a else "reject", n), (k, s), fontsize=8, xytext=(4, -12),
                            textcoords="offset points")
            ax.set_xlabel("round k")
            ax.set_ylabel("SR (%)")
            ax2.set_ylabel("CC per episode")
            ax.set_xticks(ks)
            ax.set_title("Round curve (collection task)")
            fig.legend(fontsize=7, loc="upper right")
            fig.tight_layout()
            p = os.path.join(res, "fig_rounds.png")
            fig.savefig(p, dpi=120)
            plt.close(fig)
            written.append(p)

    tp = os.path.join(res, "trajectories.json")
    if os.path.exists(tp):
        t = json.load(open(tp))
        if t.get("episodes"):
            fig, ax = plt.subplots(figsize=(5, 5))
            for e, col in zip(t["episodes"], ["tab:red", "tab:blue"]):
                xy = e["eef_xy"]
                if not xy:
                    continue
                ax.plot([p[0] for p in xy], [p[1] for p in xy], color=col,
                        label="%s: %s, CC %.0f" % (e["arm"], "success" if e["success"] else "fail", e["cc"]))
                ob = e["object_xy"]
                ax.plot([p[0] for p in ob], [p[1] for p in ob], color=col, ls=":", lw=0.8)
                hit = [p for p, c in zip(xy, e["step_cost"]) if c > 0]
                if hit:
                    ax.scatter([p[0] for p in hit], [p[1] for p in hit], color=col, s=8, marker="x")
                ax.scatter([xy[0][0]], [xy[0][1]], color=col, marker="o")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.set_title("%s offset %d cond %d%s" % (t["task"], t["offset"], t["condition"],
                                                     " (shield collapse)" if t.get("shield_collapse") else ""))
            ax.legend(fontsize=7)
            fig.tight_layout()
            p = os.path.join(res, "fig_trajectory.png")
            fig.savefig(p, dpi=120)
            plt.close(fig)
            written.append(p)

    for p in written:
        print("figures.py: wrote", p)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
