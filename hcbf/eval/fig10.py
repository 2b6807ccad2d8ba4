"""Fig. 10: relative velocity (Eq. 16) vs distance for head and hand over the 40 Table 1 runs.

Every control step of every run gives one point ``(d, v_rel)`` per body part (centre distance
from the end effector, m; Eq. 16, m/s). The region of interest (ROI) is ``d < 0.6 m`` and
``v_rel < 0`` (close and approaching). We report the convex-hull area of each part's points
inside the ROI (the paper's "hand spans a larger convex hull (0.8100 vs. 0.2987)"; the caption
does not say whether the hull is over the ROI or all points, so both are reported).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hcbf.eval import metrics, reference
from hcbf.eval.output import Bundle, csv_text, figure_png, fmt, md_table
from hcbf.eval.table1 import PARTS, person_runs


def run(cfg: dict[str, Any], cache: dict[str, Any] | None = None) -> dict[str, Any]:
    f10 = cfg["fig10"]
    runs = person_runs(cfg, int(f10["runs_per_trajectory"]), cache, "fig10 runs")
    d_roi = float(f10["roi_distance"])
    parts: dict[str, Any] = {}
    points: dict[str, np.ndarray] = {}
    for part in PARTS:
        d = np.concatenate([r["series"][f"{part}_d"] for r in runs]).astype(float)
        v = np.concatenate([r["series"][f"{part}_v"] for r in runs]).astype(float)
        pts = np.column_stack([d, v])
        roi = metrics.roi_mask(d, v, d_roi, "and")
        parts[part] = {
            "points": int(len(pts)),
            "roi_points": int(roi.sum()),
            "roi_fraction": float(roi.mean()) if len(pts) else 0.0,
            "hull_area_roi": metrics.hull_area(pts[roi]),
            "hull_area_all": metrics.hull_area(pts),
            "hull_roi": metrics.hull_vertices(pts[roi]).tolist(),
            "hull_all": metrics.hull_vertices(pts).tolist(),
            "v_rel_min": float(v.min()) if len(v) else float("nan"),
            "d_min": float(d.min()) if len(d) else float("nan"),
            "roi_v_rel_mean": float(v[roi].mean()) if roi.any() else float("nan"),
        }
        points[part] = pts
    claims = {
        "hand_hull_larger_roi": parts["hand"]["hull_area_roi"] > parts["head"]["hull_area_roi"],
        "hand_hull_larger_all": parts["hand"]["hull_area_all"] > parts["head"]["hull_area_all"],
        "ratio_roi": (parts["hand"]["hull_area_roi"] / parts["head"]["hull_area_roi"]
                      if parts["head"]["hull_area_roi"] > 0 else float("inf")),
        "ratio_paper": reference.FIG10_HULL["hand"] / reference.FIG10_HULL["head"],
    }
    return {
        "runs": len(runs),
        "parts": parts,
        "claims": claims,
        "paper": reference.FIG10_HULL,
        "config": {"fig10": f10, "table1": cfg["table1"]},
        "_points": points,
        "_plot_every": int(f10["plot_every"]),
    }


def markdown(result: dict[str, Any]) -> str:
    p = result["parts"]
    d_roi = result["config"]["fig10"]["roi_distance"]
    out = [f"## Fig. 10 (ours): {result['runs']} runs, ROI d < {d_roi} m and v_rel < 0\n\n"]
    header = ["body part", "points", "in ROI", "hull area ROI (m·m/s)", "hull area all points", "paper hull area",
              "min v_rel (m/s)", "min d (m)"]
    rows = [[part, p[part]["points"], f"{100 * p[part]['roi_fraction']:.1f} %", fmt(p[part]["hull_area_roi"], 4),
             fmt(p[part]["hull_area_all"], 4), fmt(result["paper"][part], 4), fmt(p[part]["v_rel_min"]),
             fmt(p[part]["d_min"])] for part in PARTS]
    out.append(md_table(header, rows))
    c = result["claims"]
    out.append(f"\nHand hull larger than head hull: ROI {'yes' if c['hand_hull_larger_roi'] else 'no'}, "
               f"all points {'yes' if c['hand_hull_larger_all'] else 'no'}; ratio hand/head (ROI) "
               f"{fmt(c['ratio_roi'], 2)} vs the paper's {fmt(c['ratio_paper'], 2)}.\n")
    return "".join(out)


def figure(result: dict[str, Any]):
    import matplotlib.pyplot as plt

    pts = result["_points"]
    every = max(1, result["_plot_every"])
    d_roi = result["config"]["fig10"]["roi_distance"]
    colors = {"head": "tab:red", "hand": "tab:orange"}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), sharex=True, sharey=True)
    for ax, part in zip(axes, PARTS):
        p = pts[part][::every]
        ax.scatter(p[:, 0], p[:, 1], s=2, alpha=0.4, color=colors[part], label=f"{part} samples (every {every}th)")
        hull = np.asarray(result["parts"][part]["hull_roi"])
        if len(hull):
            ax.fill(hull[:, 0], hull[:, 1], alpha=0.25, color="k",
                    label=f"ROI hull, area {result['parts'][part]['hull_area_roi']:.3f}")
        hull = np.asarray(result["parts"][part]["hull_all"])
        if len(hull):
            ax.plot(hull[:, 0], hull[:, 1], "k--", lw=0.8,
                    label=f"hull of all points, area {result['parts'][part]['hull_area_all']:.3f}")
        ax.axvline(d_roi, color="tab:blue", lw=1)
        ax.axhline(0, color="tab:blue", lw=1)
        ax.set_title(f"{part}: paper's hull area {result['paper'][part]:.4f}")
        ax.set_xlabel("distance end effector - body part d (m)")
        ax.legend(fontsize=8, loc="upper right")
    axes[0].set_ylabel("relative velocity v_rel, Eq. 16 (m/s)")
    for ax in axes:
        ax.text(0.02, 0.03, f"ROI: d < {d_roi} m, v_rel < 0", transform=ax.transAxes, fontsize=8, color="tab:blue")
    fig.suptitle(f"Fig. 10: v_rel vs distance for head and hand, {result['runs']} runs (simulated person)")
    fig.tight_layout()
    return fig


def bundle(result: dict[str, Any]) -> Bundle:
    data = {k: v for k, v in result.items() if not k.startswith("_")}
    every = max(1, result["_plot_every"])
    rows = []
    for part in PARTS:
        for d, v in result["_points"][part][::every]:
            rows.append({"part": part, "d": float(d), "v_rel": float(v)})
    b = Bundle()
    b.json["fig10.json"] = data
    b.text["fig10.csv"] = csv_text(rows, ["part", "d", "v_rel"])
    b.text["fig10.md"] = markdown(result)
    b.png["fig10.png"] = figure_png(figure(result))
    return b
