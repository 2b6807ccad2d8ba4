"""Fig. 3's numerical coverage test: how often has the plain CBF QP no solution?

Sample many configurations of the three Table 2 spheres (red / blue / green, priorities
0 / 1 / 2) around the FR3 - each sphere at a random surface gap from a random robot link
sphere, moving towards the end effector (Eq. 17's direction) at a random speed - and ask, for
the 18 CBF rows plus the joint box:

* **plain CBF (Eq. 14)**: is there any joint velocity satisfying every row? (an LP, HiGHS);
* **hierarchical CBF (Eq. 15)**: blue and green are relaxed (always satisfiable), so the question
  is whether the red rows alone fit in the box (LP);
* and what the project's filter (``SafetyStep`` / ``HierarchicalCBFFilter``) does in either mode
  (its fallback stage), as a cross-check.

Two joint boxes: the one the simulations use (velocity limits intersected with the reachable
window ``dq +- a_max dt`` around ``dq = 0``, ``dt`` = 0.01 s) and the velocity limits alone.
Configurations: the simulations' start configuration ``q0`` and uniformly random ones.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hcbf.eval import metrics
from hcbf.eval.output import Bundle, csv_text, figure_png, md_table
from hcbf.eval.progress import parallel_map

OBSTACLES = ("red", "blue", "green")
PRIORITY = {"red": 0, "blue": 1, "green": 2}
BOXES = ("accel_window", "velocity_box")
CHUNK = 250


def lp_margin(C: np.ndarray, lower: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Largest ``t <= 1`` with ``C x >= lower + t`` for some ``lo <= x <= hi`` (an LP, HiGHS).

    ``t >= 0``: the rows fit in the box (feasible), with slack ``t`` on every row; ``t < 0``: no
    joint velocity satisfies them all (infeasible), ``-t`` is the smallest uniform shortfall.
    """
    from scipy.optimize import linprog

    if C.shape[0] == 0:
        return 1.0
    n = C.shape[1]
    cost = np.zeros(n + 1)
    cost[-1] = -1.0
    A = np.hstack([-C, np.ones((C.shape[0], 1))])
    res = linprog(cost, A_ub=A, b_ub=-lower, bounds=[*zip(lo, hi), (None, 1.0)], method="highs")
    if res.status != 0:  # pragma: no cover - the LP is always feasible and bounded
        raise RuntimeError(f"margin LP failed: {res.message}")
    return float(-res.fun)


#: LP margins above this count as feasible (HiGHS' feasibility tolerance is 1e-7).
FEASIBLE_MARGIN = -1e-9


def _lp_feasible(C: np.ndarray, lower: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Is ``{x : C x >= lower, lo <= x <= hi}`` non-empty?"""
    return lp_margin(C, lower, lo, hi) >= FEASIBLE_MARGIN


def run_chunk(task: dict[str, Any]) -> list[dict[str, Any]]:
    from hcbf.eval.common import fr3_model
    from services.safety.barrier import SphereObstacles, barrier_rows
    from services.safety.step import SafetyStep
    from services.scenario import DEFAULT_Q0, TABLE2_SAFETY
    from services.safety.filter import FilterConfig

    cfg = task["cfg"]
    model = fr3_model()
    rng = np.random.default_rng(np.random.SeedSequence([int(cfg["seed"]), task["set_index"], task["chunk"]]))
    safety = dict(TABLE2_SAFETY)
    safety.update(cfg["safety"])
    fc = {"gamma_default": float(safety["gamma"]), "beta": {int(k): float(v) for k, v in safety["beta"].items()},
          "performance_weight": float(safety["performance_weight"]), "acceleration_aware": {}}
    steps = {m: SafetyStep(model, FilterConfig(mode=m, **fc)) for m in ("cbf", "hcbf")}
    radii = np.array([float(cfg["radii"][n]) for n in OBSTACLES])
    prios = np.array([PRIORITY[n] for n in OBSTACLES])
    q0 = np.asarray(DEFAULT_Q0, dtype=float)
    gamma = np.full(len(OBSTACLES), float(safety["gamma"]))
    out = []
    for _ in range(task["count"]):
        q = q0.copy() if task["set"] == "q0" else model.random_configuration(rng, margin=0.1)
        kin = model.compute(q)
        m = len(kin.sphere_radii)
        pos, vel, links = [], [], []
        for i in range(len(OBSTACLES)):
            j = int(rng.integers(m))
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            gap = rng.uniform(*cfg["gap"])
            p = kin.sphere_positions[j] + u * (kin.sphere_radii[j] + radii[i] + gap)
            to_ee = kin.ee_position - p
            speed = rng.uniform(*cfg["speed"])
            vel.append(speed * to_ee / max(np.linalg.norm(to_ee), 1e-9))
            pos.append(p)
            links.append(j)
        obstacles = SphereObstacles(np.array(pos), np.array(vel), radii, prios, list(OBSTACLES))
        rows = barrier_rows(kin.sphere_positions, kin.sphere_jacobians, kin.sphere_radii, obstacles, gamma)
        red_rows = rows.obstacle_of_row == 0
        qdot_perf = rng.normal(size=model.n) * float(cfg["nominal_speed"])
        rec: dict[str, Any] = {
            "set": task["set"],
            "q": q.tolist(),
            "positions": np.array(pos).tolist(),
            "h_min": rows.h.min(axis=1).tolist(),
            "links": links,  # index of the robot sphere each obstacle was placed next to
        }
        for box in BOXES:
            dq, dt = (np.zeros(model.n), float(cfg["dt"])) if box == "accel_window" else (None, None)
            lo, hi = steps["cbf"].bounds(q, dq, dt)
            rec[f"{box}_plain_margin"] = lp_margin(rows.C, rows.lower, lo, hi)
            rec[f"{box}_hier_margin"] = lp_margin(rows.C[red_rows], rows.lower[red_rows], lo, hi)
            rec[f"{box}_plain_feasible"] = rec[f"{box}_plain_margin"] >= FEASIBLE_MARGIN
            rec[f"{box}_hier_feasible"] = rec[f"{box}_hier_margin"] >= FEASIBLE_MARGIN
            for mode, step in steps.items():
                res = step(q, qdot_perf, obstacles, kin=kin, dq=dq, dt=dt)
                rec[f"{box}_{mode}_stage"] = res.stage
                rec[f"{box}_{mode}_status"] = res.status
        out.append(rec)
    return out


def tasks(cfg: dict[str, Any]) -> list[dict[str, Any]]:
    cov = cfg["coverage"]
    n = int(cov["samples"])
    out = []
    for si, s in enumerate(cov["configurations"]):
        for c, start in enumerate(range(0, n, CHUNK)):
            out.append({"cfg": cov, "set": s, "set_index": si, "chunk": c, "count": min(CHUNK, n - start)})
    return out


def _rate(k: int, n: int, level: float = 0.95) -> dict[str, Any]:
    return {"count": k, "n": n, "rate": k / n if n else float("nan"), "ci": list(metrics.wilson_interval(k, n, level))}


def run(cfg: dict[str, Any]) -> dict[str, Any]:
    chunks = parallel_map(run_chunk, tasks(cfg), cfg["jobs"], "coverage samples")
    samples = [s for c in chunks for s in c]
    summary: dict[str, Any] = {}
    for s in cfg["coverage"]["configurations"]:
        ss = [x for x in samples if x["set"] == s]
        n = len(ss)
        summary[s] = {}
        for box in BOXES:
            plain_inf = sum(not x[f"{box}_plain_feasible"] for x in ss)
            hier_inf = sum(not x[f"{box}_hier_feasible"] for x in ss)
            cbf_fail = sum(x[f"{box}_cbf_stage"] not in ("fast", "primary") for x in ss)
            hcbf_fail = sum(x[f"{box}_hcbf_stage"] not in ("fast", "primary") for x in ss)
            dis = [x for x in ss if (x[f"{box}_cbf_stage"] in ("fast", "primary")) != x[f"{box}_plain_feasible"]]
            disagree = len(dis)
            summary[s][box] = {
                "plain_infeasible": _rate(plain_inf, n),
                "hierarchical_infeasible": _rate(hier_inf, n),
                "filter_cbf_fallback": _rate(cbf_fail, n),
                "filter_hcbf_fallback": _rate(hcbf_fail, n),
                "filter_vs_lp_disagreements": disagree,
                "disagreement_lp_margin_max": max((x[f"{box}_plain_margin"] for x in dis), default=None),
                "hcbf_stages": {st: sum(x[f"{box}_hcbf_stage"] == st for x in ss)
                                for st in ("fast", "primary", "secondary", "last_resort", "stop")},
            }
    return {"summary": summary, "config": cfg["coverage"], "_samples": samples}


def markdown(result: dict[str, Any]) -> str:
    cov = result["config"]
    out = [f"## Coverage test (ours): {cov['samples']} random configurations of the three spheres per set\n\n",
           f"Each sphere at a surface gap in {cov['gap']} m from a random robot link sphere, moving towards the end "
           f"effector at {cov['speed']} m/s. Infeasible = no joint velocity satisfies the strict rows within the box "
           "(LP). Plain CBF: all 18 rows strict. Hierarchical: only red strict (blue/green relaxed).\n\n"]
    header = ["configurations", "joint box", "plain CBF infeasible", "hierarchical infeasible",
              "filter cbf fell back", "filter hcbf fell back", "filter vs LP disagreements"]
    rows = []
    names = {"accel_window": "velocity limits ∩ dq ± a_max dt (sims)", "velocity_box": "velocity limits only"}
    for s, by_box in result["summary"].items():
        for box, v in by_box.items():
            cell = lambda r: f"{100 * r['rate']:.1f} % [{100 * r['ci'][0]:.1f}, {100 * r['ci'][1]:.1f}]"  # noqa: E731
            rows.append([s, names[box], cell(v["plain_infeasible"]), cell(v["hierarchical_infeasible"]),
                         cell(v["filter_cbf_fallback"]), cell(v["filter_hcbf_fallback"]),
                         v["filter_vs_lp_disagreements"]])
    out.append(md_table(header, rows))
    out.append("\nRates with 95 % Wilson intervals. 'fell back' = the filter's primary QP did not give the answer "
               "(cbf: priority-blind best effort; hcbf: secondary / last resort).\n")
    if any(v["filter_vs_lp_disagreements"] for by_box in result["summary"].values() for v in by_box.values()):
        m = max((v["disagreement_lp_margin_max"] or 0.0) for by_box in result["summary"].values()
                for v in by_box.values())
        out.append(f"\nDisagreements are samples where the LP finds a strictly feasible point (every row satisfied "
                   f"with a margin of up to {m:.3f} m/s) but the filter's primary stage gave up. In the case we inspected "
                   "ProxSuite returned "
                   "PROXQP_PRIMAL_INFEASIBLE on the first working-set round (one real row padded with inactive "
                   "rows) although its iterate satisfied that row and the box. The filter then takes its "
                   "fallback; see the report's notes on the shared code.\n")
    return "".join(out)


def figure(result: dict[str, Any]):
    import matplotlib.pyplot as plt

    from hcbf.eval.common import fr3_model

    samples = result["_samples"]
    model = fr3_model()
    names = [n.replace("fr3_", "") for n in model.sphere_names]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), gridspec_kw={"width_ratios": [1.2, 1, 1]})
    # (a) where the plain CBF has no solution: fraction of infeasible samples per x-z cell
    # (every sphere of a sample counts in its cell), q0 set, simulations' box.
    ax = axes[0]
    ss = [x for x in samples if x["set"] == "q0"] or samples
    pts = np.array([p for x in ss for p in x["positions"]])
    bad = np.array([not x["accel_window_plain_feasible"] for x in ss for _ in x["positions"]], dtype=float)
    xe = np.linspace(pts[:, 0].min(), pts[:, 0].max(), 25)
    ze = np.linspace(pts[:, 2].min(), pts[:, 2].max(), 20)
    total, _, _ = np.histogram2d(pts[:, 0], pts[:, 2], [xe, ze])
    hits, _, _ = np.histogram2d(pts[:, 0], pts[:, 2], [xe, ze], weights=bad)
    frac = np.where(total >= 3, hits / np.maximum(total, 1), np.nan)
    mesh = ax.pcolormesh(xe, ze, frac.T, cmap="Oranges", vmin=0, vmax=1, shading="flat")
    fig.colorbar(mesh, ax=ax, label="fraction of samples: plain CBF QP infeasible")
    kin = model.compute(np.asarray(ss[0]["q"]))
    P = kin.sphere_positions
    ax.plot(P[:, 0], P[:, 2], "b-o", ms=4, lw=2, label="robot link spheres (centres)")
    ax.plot(kin.ee_position[0], kin.ee_position[2], "b*", ms=10, label="end effector")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="box")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title("Where conflicts occur (q0, sim box), side view")
    # (b) by the robot link the closest sphere is next to
    ax = axes[1]
    width = 0.2
    xs = np.arange(len(names))
    for k, (box, key, label, color, hatch) in enumerate((
            ("accel_window", "plain", "plain CBF, sim box", "tab:orange", None),
            ("accel_window", "hier", "hierarchical, sim box", "k", None),
            ("velocity_box", "plain", "plain CBF, velocity box", "tab:orange", "//"),
            ("velocity_box", "hier", "hierarchical, velocity box", "k", "//"))):
        rates = []
        for j in range(len(names)):
            sel = [x for x in samples if x["links"][int(np.argmin(x["h_min"]))] == j]
            rates.append(np.mean([not x[f"{box}_{key}_feasible"] for x in sel]) if sel else np.nan)
        ax.bar(xs + (k - 1.5) * width, rates, width, color=color, alpha=0.85 if hatch is None else 0.35, hatch=hatch,
               label=label)
    ax.set_xticks(xs, names, fontsize=8)
    ax.set_xlabel("robot sphere next to the closest obstacle")
    ax.set_ylabel("fraction of samples with no QP solution")
    ax.set_title("Infeasibility by link (all configuration sets)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    # (c) infeasible fraction vs the smallest barrier value of the sample.
    ax = axes[2]
    bins = np.linspace(min(result["config"]["gap"]), max(result["config"]["gap"]), 9)
    centres = 0.5 * (bins[1:] + bins[:-1])
    h = np.array([min(x["h_min"]) for x in samples])
    for box, ls in (("accel_window", "-"), ("velocity_box", "--")):
        for key, color, label in ((f"{box}_plain_feasible", "tab:orange", "plain CBF"),
                                  (f"{box}_hier_feasible", "k", "hierarchical")):
            inf = np.array([not x[key] for x in samples], dtype=float)
            frac = [inf[(h >= lo) & (h < hi)].mean() if np.any((h >= lo) & (h < hi)) else np.nan
                    for lo, hi in zip(bins[:-1], bins[1:])]
            ax.plot(centres, frac, ls, color=color, marker="o", ms=3,
                    label=f"{label}, {'sim box' if box == 'accel_window' else 'velocity box'}")
    ax.set_xlabel("smallest barrier value h over the three spheres (m)")
    ax.set_ylabel("fraction of samples with no QP solution")
    ax.set_title("Infeasibility vs closeness (all configuration sets)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7)
    fig.suptitle("Fig. 3 equivalent: numerical coverage test of the CBF QP (18 rows + joint box)")
    fig.tight_layout()
    return fig


def bundle(result: dict[str, Any]) -> Bundle:
    rows = []
    for x in result["_samples"]:
        row = {"set": x["set"]}
        for i, n in enumerate(OBSTACLES):
            row[f"{n}_x"], row[f"{n}_y"], row[f"{n}_z"] = x["positions"][i]
            row[f"{n}_h"] = x["h_min"][i]
        for box in BOXES:
            row[f"{box}_plain_feasible"] = int(x[f"{box}_plain_feasible"])
            row[f"{box}_plain_margin"] = x[f"{box}_plain_margin"]
            row[f"{box}_hier_margin"] = x[f"{box}_hier_margin"]
            row[f"{box}_hier_feasible"] = int(x[f"{box}_hier_feasible"])
            row[f"{box}_cbf_stage"] = x[f"{box}_cbf_stage"]
            row[f"{box}_hcbf_stage"] = x[f"{box}_hcbf_stage"]
        rows.append(row)
    data = {k: v for k, v in result.items() if not k.startswith("_")}
    b = Bundle()
    b.json["coverage.json"] = data
    b.text["coverage.csv"] = csv_text(rows)
    b.text["coverage.md"] = markdown(result)
    b.png["coverage.png"] = figure_png(figure(result))
    return b
