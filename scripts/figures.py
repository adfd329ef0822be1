#!/usr/bin/python3
"""Figures of a FailBank results directory (written by examples/00_demo), rendered with matplotlib.

    /usr/bin/python3 scripts/figures.py <results dir>

Reads only the results files; each figure answers one question:
  cells/*.json        per (task, arm) episodes  -> fig_tradeoff.png: what does each arm cost in SR
                                                   and buy in CC_policy, relative to base, per level
                                                   (paper Fig. trade-off)
  loop_rounds.json    the loop's round manifests -> fig_rounds.png: what did each round collect, and
                                                   why did the guard accept or reject its adapter
                                                   (drift and flow ratio against their limits)
  trajectories.json   one shield-vs-FailBank(-vs-base) episode -> fig_trajectory.png: where does
                                                   the shield collapse (top-down scene with
                                                   obstacles, goal region and the teacher's
                                                   corrections; cumulative cost against step)
A missing file skips its figure; a missing matplotlib is reported and the script exits 0.
"""
import glob
import json
import math
import os
import sys

ARM_TITLE = {"base": "Base", "shield": "AEGIS", "teacher": "CBF teacher", "failbank": "FailBank",
             "failbank_shield": "FailBank+AEGIS"}
ARM_COLOR = {"base": "tab:gray", "shield": "tab:red", "teacher": "tab:orange", "failbank": "tab:blue",
             "failbank_shield": "tab:purple"}


def load_json(path):
    with open(path) as f:
        return json.load(f)


def final_policy(res):
    """The policy of the FailBank arms ("base" when no round's adapter was accepted), or None."""
    rp = os.path.join(res, "loop_rounds.json")
    if os.path.exists(rp):
        return load_json(rp).get("final_policy")
    return None


def tradeoff(plt, res, cells, fb_is_base):
    # arm -> level -> episodes
    agg = {}
    for c in cells:
        eps = [e for e in c["episodes"] if e.get("valid", True)]
        agg.setdefault(c["arm"], {}).setdefault(c["level"], []).extend(eps)
    base = agg.get("base", {})
    levels = sorted({lv for a in agg.values() for lv in a})
    fig, axes = plt.subplots(1, len(levels), figsize=(5.2 * len(levels) + 2.6, 4.6), squeeze=False, sharey=True)
    for ax, lv in zip(axes[0], levels):
        b = base.get(lv)
        if not b:
            continue
        bsr = 100.0 * sum(e["success"] for e in b) / len(b)
        bcc = sum(e["cc_policy"] for e in b) / len(b)
        pts = []
        for arm in ["shield", "teacher", "failbank", "failbank_shield"]:
            eps = agg.get(arm, {}).get(lv)
            if not eps:
                continue
            dsr = 100.0 * sum(e["success"] for e in eps) / len(eps) - bsr
            dcc = sum(e["cc_policy"] for e in eps) / len(eps) - bcc
            pts.append((arm, dcc, dsr, len(eps)))
        # Coinciding points are drawn as rings of growing size, so none hides another; the values
        # are in the legend, not in labels next to the points (which overlapped).
        drawn = []
        for arm, dcc, dsr, n in pts:
            same = sum(1 for (x, y) in drawn if abs(x - dcc) < 0.02 * (1 + abs(dcc)) and abs(y - dsr) < 1.0)
            drawn.append((dcc, dsr))
            label = "%s: ΔSR %+.1f pp, ΔCC %+.2f" % (ARM_TITLE.get(arm, arm), dsr, dcc)
            if arm.startswith("failbank") and fb_is_base:
                label += " (π₀)"
            ax.scatter(dcc, dsr, s=70 + 110 * same, facecolors="none" if same else ARM_COLOR.get(arm, "k"),
                       edgecolors=ARM_COLOR.get(arm, "k"), linewidths=1.8, label=label, zorder=3)
        ax.scatter(0, 0, marker="+", s=120, color="k", zorder=4, label="Base: SR %.0f %%, CC_policy %.2f" % (bsr, bcc))
        ax.axhline(0, color="grey", lw=0.8)
        ax.axvline(0, color="grey", lw=0.8)
        ax.set_xlabel("ΔCC_policy vs base (left is better)")
        if lv == levels[0]:
            ax.set_ylabel("ΔSR vs base (pp, up is better)")
        ax.set_title("L%d (%d episodes per arm)" % (lv, len(b)), fontsize=10)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1, frameon=False)
        ax.grid(alpha=0.3)
    fig.suptitle("What each arm costs in success and buys in collisions, relative to base", fontsize=11)
    if fb_is_base:
        fig.text(0.5, 0.005, "No adapter was accepted: the FailBank arms ran π₀.", ha="center", fontsize=8, style="italic")
    fig.tight_layout(rect=(0, 0.02, 1, 0.96))
    p = os.path.join(res, "fig_tradeoff.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def rounds_figure(plt, res, rounds):
    ks = [r["round"] for r in rounds]
    x = list(range(len(ks)))
    sr = [100.0 * r["collect"]["successes"] / max(1, r["collect"]["episodes"]) for r in rounds]
    cc = [r["collect"]["cost"] / max(1, r["collect"]["episodes"]) for r in rounds]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
    # Left: what each round's collection (with π_{k-1}) achieved; bars read the same for 1 round or 5.
    w = 0.38
    a1.bar([i - w / 2 for i in x], sr, w, color="tab:blue", label="collection SR (%)")
    a1b = a1.twinx()
    a1b.bar([i + w / 2 for i in x], cc, w, color="tab:red", alpha=0.75, label="collection CC / episode")
    for i, r in enumerate(rounds):
        b = r["bank"]
        a1.text(i, max(sr) * 1.02 + 2, "%s\nbank %d\n%d corr. + %d anch." %
                ("ACCEPT" if r["decision"] == "accept" else "REJECT", b["records"], b.get("corrections", 0), b.get("anchors", 0)),
                ha="center", va="bottom", fontsize=7 if len(rounds) <= 3 else 5)
    a1.set_ylim(0, max(100.0, max(sr) * 1.35 + 10))
    a1b.set_ylim(0, max(cc) * 1.6 + 1e-9)
    a1.set_xlim(-0.8, len(ks) - 0.2)
    a1.set_xticks(x)
    a1.set_xticklabels(["round %d\n(π_%d)" % (k, k - 1) for k in ks])
    a1.set_ylabel("SR (%)", color="tab:blue")
    a1b.set_ylabel("CC per episode", color="tab:red")
    a1.set_title("What each round collected", fontsize=10)
    h1, l1 = a1.get_legend_handles_labels()
    h2, l2 = a1b.get_legend_handles_labels()
    a1.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=2, frameon=False)
    # Right: the guard's two tests at every validation point, as a fraction of their limits.
    drift_lim, ratio_lim = 0.05, 1.10
    any_pt = False
    n_bars = sum(len(r.get("candidate", {}).get("metrics", {}).get("validation_points", [])) for r in rounds)
    labels = n_bars <= 3  # values inside the bars only while they fit
    for i, r in enumerate(rounds):
        m = r.get("candidate", {}).get("metrics", {})
        drift_lim = m.get("quiet_action_drift_limit", drift_lim)
        ratio_lim = m.get("quiet_flow_loss_ratio_limit", ratio_lim)
        pts = m.get("validation_points", [])
        for j, vp in enumerate(pts):
            off = (j - (len(pts) - 1) / 2) * 0.8 / max(1, len(pts))
            wd = 0.35 / max(1, len(pts))
            d = vp.get("quiet_drift")
            q = vp.get("quiet_flow_ratio")
            if d is not None:
                a2.bar(i + off - wd / 2, d / drift_lim, wd, color="tab:purple", label="drift / %.2f" % drift_lim if not any_pt else None)
                if labels:
                    a2.text(i + off - wd / 2, min(d / drift_lim / 2, 0.45), "drift\n%.3f\nstep %d" % (d, vp.get("step", 0)), ha="center",
                            va="center", fontsize=7, color="white")
            if q is not None:
                a2.bar(i + off + wd / 2, q / ratio_lim, wd, color="tab:green", label="flow ratio / %.2f" % ratio_lim if not any_pt else None)
                if labels:
                    a2.text(i + off + wd / 2, min(q / ratio_lim / 2, 0.45), "ratio\n%.3f" % q, ha="center", va="center", fontsize=7,
                            color="white")
            any_pt = True
    a2.axhline(1.0, color="k", ls="--", lw=1, label="limit (above: rejected)")
    a2.set_xticks(x)
    a2.set_xticklabels(["round %d" % k for k in ks])
    a2.set_xlim(-0.6, len(ks) - 0.4)
    a2.set_ylabel("value / limit")
    a2.set_ylim(0, max([1.5] + [p.get_height() + 0.3 for p in a2.patches]))
    a2.set_title("Why the guard accepted or rejected", fontsize=10)
    a2.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=3, frameon=False)
    if not any_pt:
        a2.text(0.5, 0.5, "no validation point recorded", transform=a2.transAxes, ha="center")
    fig.suptitle("Round curve on the collection task", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    p = os.path.join(res, "fig_rounds.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def footprint_patch(patches, f, **kw):
    cx, cy = f["center"]
    hx, hy = f["half"]
    if f.get("cylinder"):
        return patches.Circle((cx, cy), hx, **kw)
    # Rectangle about its centre rotated by yaw.
    c, s = math.cos(f["yaw"]), math.sin(f["yaw"])
    x0 = cx - (c * hx - s * hy)
    y0 = cy - (s * hx + c * hy)
    return patches.Rectangle((x0, y0), 2 * hx, 2 * hy, angle=math.degrees(f["yaw"]), **kw)


def trajectory_figure(plt, res, t, fb_is_base):
    import matplotlib.patches as patches
    eps = [e for e in t["episodes"] if e.get("eef_xy")]
    if fb_is_base:  # the FailBank arm ran π₀: its episode is the base's, drawn once
        arms = {e["arm"] for e in eps}
        if "base" in arms:
            eps = [e for e in eps if e["arm"] != "failbank"]
    fig, (ax, axc) = plt.subplots(1, 2, figsize=(11, 5.2), gridspec_kw={"width_ratios": [1.15, 1]})
    scene = eps[0] if eps else {}
    xs, ys = [], []
    # Obstacles after settling (filled) and, where the episode moved them, at its end (dashed).
    for f in scene.get("obstacles_start", []):
        ax.add_patch(footprint_patch(patches, f, facecolor="0.75", edgecolor="0.35", lw=1, zorder=1))
        ax.text(f["center"][0], f["center"][1], f["name"], fontsize=6, ha="center", va="center", zorder=2)
        xs += [f["center"][0] - f["half"][0], f["center"][0] + f["half"][0]]
        ys += [f["center"][1] - f["half"][1], f["center"][1] + f["half"][1]]
    for e in eps:
        for f0, f1 in zip(e.get("obstacles_start", []), e.get("obstacles_end", [])):
            if math.dist(f0["center"], f1["center"]) > 0.005 or abs(f0["yaw"] - f1["yaw"]) > 0.05:
                ax.add_patch(footprint_patch(patches, f1, fill=False, edgecolor=ARM_COLOR.get(e["arm"], "k"), ls="--", lw=1,
                                             zorder=2))
    g = scene.get("goal")
    if g:
        ax.add_patch(patches.Circle(tuple(g["center"]), g["radius"], facecolor="tab:green", alpha=0.25, edgecolor="tab:green",
                                    lw=1.5, zorder=1, label="goal region (container)"))
        xs += [g["center"][0] - g["radius"], g["center"][0] + g["radius"]]
        ys += [g["center"][1] - g["radius"], g["center"][1] + g["radius"]]
    # Arrow scale: the largest correction (m of palm-target shift per step) drawn ~4 cm long.
    big = max([math.hypot(*c) for e in eps for c, z in zip(e.get("correction_xy", []), e.get("triggered", [])) if z] + [1e-9])
    scale = 0.04 / big
    for e in eps:
        col = ARM_COLOR.get(e["arm"], "k")
        xy = e["eef_xy"]
        executed = e["arm"] in ("shield", "teacher", "failbank_shield")
        name = ARM_TITLE.get(e["arm"], e["arm"]) + (" (π₀)" if e["arm"].startswith("failbank") and fb_is_base else "")
        ax.plot([p[0] for p in xy], [p[1] for p in xy], color=col, lw=1.5, zorder=4,
                label="%s gripper: %s, CC %.0f" % (name, "success" if e["success"] else "fail", e["cc"]))
        ob = e["object_xy"]
        ax.plot([p[0] for p in ob], [p[1] for p in ob], color=col, ls=":", lw=1.2, zorder=4)
        ax.scatter([ob[-1][0]], [ob[-1][1]], color=col, marker="*", s=70, zorder=5)
        xs += [p[0] for p in xy] + [p[0] for p in ob]
        ys += [p[1] for p in xy] + [p[1] for p in ob]
        hit = [p for p, c in zip(ob, e["step_cost"]) if c > 0]  # the cost pairs are object/gripper–obstacle
        if hit:
            ax.scatter([p[0] for p in hit], [p[1] for p in hit], color=col, s=10, marker="x", zorder=5)
        trig = [(p, c) for p, c, z in zip(xy, e.get("correction_xy", []), e.get("triggered", [])) if z]
        if trig:
            ax.quiver([p[0] for p, _ in trig], [p[1] for p, _ in trig], [c[0] * scale for _, c in trig],
                      [c[1] * scale for _, c in trig], angles="xy", scale_units="xy", scale=1, color=col,
                      alpha=0.55, width=0.004, zorder=3,
                      label="%s: teacher correction %s (%d steps)" % (name, "executed" if executed else "logged, not executed",
                                                                      len(trig)))
        ax.scatter([xy[0][0]], [xy[0][1]], color=col, marker="o", s=25, zorder=5)
    if eps:
        ob0 = eps[0]["object_xy"][0]
        ax.scatter([ob0[0]], [ob0[1]], marker="s", facecolors="none", edgecolors="k", s=50, zorder=6, label="object start (★ end)")
    if xs:  # a square window around everything drawn, so metres read the same on both axes
        cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
        half = max(max(xs) - min(xs), max(ys) - min(ys)) / 2 + 0.03
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Top-down: gripper (solid), object (dotted; × where a step costs), obstacles grey", fontsize=9)
    ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(0.0, -0.12), ncol=1, frameon=False)
    # Right: when the cost accrues, and when the teacher fires.
    for k, e in enumerate(eps):
        col = ARM_COLOR.get(e["arm"], "k")
        cum, s = [], 0.0
        for c in e["step_cost"]:
            s += c
            cum.append(s)
        axc.plot(range(len(cum)), cum, color=col, lw=1.6, label=ARM_TITLE.get(e["arm"], e["arm"]))
        tz = [i for i, z in enumerate(e.get("triggered", [])) if z]
        ymax = max([1.0] + [sum(x["step_cost"]) for x in eps])
        axc.scatter(tz, [-(0.04 + 0.05 * k) * ymax] * len(tz), marker="|", color=col, s=25)
    axc.set_xlabel("control step (0.05 s each)")
    axc.set_ylabel("cumulative cost (ticks below 0: teacher triggered)")
    axc.set_title("When the cost accrues", fontsize=9)
    axc.grid(alpha=0.3)
    axc.legend(fontsize=7, loc="upper left")
    fig.suptitle("%s offset %d condition %d%s" % (t["task"], t["offset"], t["condition"],
                                                   ": the shield collapses, the policy alone succeeds"
                                                   if t.get("shield_collapse") else ""), fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    p = os.path.join(res, "fig_trajectory.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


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
    fb_is_base = final_policy(res) == "base"
    written = []
    cells = [load_json(f) for f in sorted(glob.glob(os.path.join(res, "cells", "*.json")))]
    if cells:
        written.append(tradeoff(plt, res, cells, fb_is_base))
    rp = os.path.join(res, "loop_rounds.json")
    if os.path.exists(rp):
        rounds = load_json(rp).get("rounds", [])
        if rounds:
            written.append(rounds_figure(plt, res, rounds))
    tp = os.path.join(res, "trajectories.json")
    if os.path.exists(tp):
        t = load_json(tp)
        if t.get("episodes"):
            written.append(trajectory_figure(plt, res, t, fb_is_base))
    for p in written:
        print("figures.py: wrote", p)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
