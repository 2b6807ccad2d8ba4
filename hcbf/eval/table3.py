"""Table 3: plain CBF vs hierarchical CBF in the Easy / Medium / Hard scenarios of Table 2.

Each run is ``hcbf.sim.run_simulation`` on ``builtin_scenario(scenario, seed)`` (three spheres
red / blue / green at priorities 0 / 1 / 2 chasing the end effector with Eq. 17) with the
``table3`` section of the eval config; both methods see the same seeds (paired runs). A run
reports the tracking RMSE, ``d_min`` per sphere (smallest surface distance to any robot
sphere), ``delta_max`` of blue and green (the largest relaxation the filter used) and whether
each sphere's barrier went below ``-hcbf.sim.VIOLATION_TOLERANCE`` (``violated``).
"""

from __future__ import annotations

import statistics
from typing import Any

import numpy as np

from hcbf.eval import metrics, reference
from hcbf.eval.output import Bundle, csv_text, figure_png, fmt, md_table
from hcbf.eval.progress import parallel_map

OBSTACLES = ("red", "blue", "green")
LEVEL_NAME = {1: "blue", 2: "green"}


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """One (scenario, method, seed) run; module-level so worker processes can import it."""
    from hcbf.eval.common import fr3_model, table2_scenario
    from hcbf.sim import run_simulation

    cfg = task["cfg"]
    scenario = table2_scenario(task["scenario"], task["seed"], cfg)
    model = fr3_model(cfg.get("link_radii"))
    audit = _FallbackAudit(model, scenario, task["method"])
    res = run_simulation(scenario, task["method"], seed=task["seed"], model=model, on_step=audit)
    by_name = {o["name"]: o for o in res.obstacles}
    levels = {o["name"]: o["priority"] for o in res.obstacles}
    delta = {LEVEL_NAME.get(int(k), k): float(v) for k, v in res.delta_max.items()}
    row = {
        "scenario": task["scenario"],
        "method": task["method"],
        "seed": int(task["seed"]),
        "rmse": float(res.rmse),
        "d_min": {n: float(by_name[n]["d_min"]) for n in OBSTACLES},
        "delta_max": {n: float(delta.get(n, 0.0)) for n in ("blue", "green")},
        "violated": {n: bool(by_name[n]["violated"]) for n in OBSTACLES},
    }
    detail = {
        "status_counts": dict(res.status_counts),
        "steps": int(res.steps),
        "limit_hits": int(res.limit_hits),
        "priorities": levels,
        "h_min": {n: float(by_name[n]["h_min"]) for n in OBSTACLES},
        "fallback_steps": audit.fallbacks,
        "fallback_steps_lp_feasible": audit.feasible,
        "fallback_lp_margin_max": audit.margin_max,
    }
    return {"row": row, "detail": detail}


class _FallbackAudit:
    """``on_step`` check: is a cycle the filter could not solve with its primary QP really infeasible?

    For every step that ended in a fallback stage, an LP (HiGHS) tests whether the primary
    problem's strict rows (all rows for ``cbf``, the priority-0 rows for ``hcbf``; Table 3 sets
    no caps) fit in the same joint box. A feasible LP means the fallback was spurious.
    """

    def __init__(self, model, scenario, method: str) -> None:
        from services.safety.step import SafetyStep

        self.model = model
        self.step = SafetyStep(model, scenario.filter_config(mode=method))
        self.method = method
        self.dt = scenario.dt
        self.q = np.asarray(scenario.q0, dtype=float).copy()
        self.dq = np.zeros(model.n)
        self.fallbacks = 0
        self.feasible = 0
        self.margin_max = 0.0  # largest LP margin among the spurious fallbacks (m/s)

    def __call__(self, rec) -> None:
        if rec.result.stage not in ("fast", "primary"):
            from hcbf.eval.coverage import FEASIBLE_MARGIN, lp_margin
            from services.safety.barrier import barrier_rows

            kin = self.model.compute(self.q)  # the state the filter saw
            lo, hi = self.step.bounds(self.q, self.dq, self.dt)
            obs = rec.obstacles
            gamma = self.step.filter._gamma_table[obs.priorities]
            rows = barrier_rows(kin.sphere_positions, kin.sphere_jacobians, kin.sphere_radii, obs, gamma,
                                self.step.config.epsilon)
            strict = np.ones(len(rows.lower), bool)
            if self.method == "hcbf":
                strict = obs.priorities[rows.obstacle_of_row] == 0
            self.fallbacks += 1
            margin = lp_margin(rows.C[strict], rows.lower[strict], lo, hi)
            if margin >= FEASIBLE_MARGIN:
                self.feasible += 1
                self.margin_max = max(self.margin_max, margin)
        self.q = rec.q.copy()
        self.dq = rec.dq.copy()


def tasks(cfg: dict[str, Any]) -> list[dict[str, Any]]:
    t3 = cfg["table3"]
    seeds = range(int(t3["first_seed"]), int(t3["first_seed"]) + int(t3["seeds"]))
    return [
        {"scenario": sc, "method": m, "seed": s, "cfg": t3}
        for sc in t3["scenarios"]
        for m in t3["methods"]
        for s in seeds
    ]


def _stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {"mean": float("nan"), "median": float("nan"), "sd": float("nan"), "min": float("nan"), "max": float("nan")}
    return {
        "mean": statistics.fmean(values),
        "median": statistics.median(values),
        "sd": statistics.stdev(values) if len(values) > 1 else 0.0,
        "min": min(values),
        "max": max(values),
    }


def summarize(rows: list[dict], details: list[dict], level: float = 0.95) -> dict[str, Any]:
    groups: dict[tuple[str, str], list[int]] = {}
    for i, r in enumerate(rows):
        groups.setdefault((r["scenario"], r["method"]), []).append(i)
    for m in sorted({r["method"] for r in rows}):
        groups[("all", m)] = [i for i, r in enumerate(rows) if r["method"] == m]
    out: dict[str, Any] = {}
    for (sc, m), idx in groups.items():
        rs = [rows[i] for i in idx]
        ds = [details[i] for i in idx]
        n = len(rs)
        viol = {}
        for o in OBSTACLES:
            k = sum(r["violated"][o] for r in rs)
            viol[o] = {
                "count": k,
                "rate": k / n if n else float("nan"),
                "ci": list(metrics.wilson_interval(k, n, level)),
                "ci_exact": list(metrics.clopper_pearson_interval(k, n, level)),
            }
        k_any = sum(any(r["violated"].values()) for r in rs)
        steps = sum(d["steps"] for d in ds)
        status = {s: sum(d["status_counts"].get(s, 0) for d in ds) for s in ("ok", "relaxed", "degraded", "infeasible")}
        out.setdefault(sc, {})[m] = {
            "n": n,
            "violation": viol,
            "any_violation": {"count": k_any, "rate": k_any / n if n else float("nan"),
                              "ci": list(metrics.wilson_interval(k_any, n, level))},
            "rmse": _stats([r["rmse"] for r in rs]),
            "d_min": {o: _stats([r["d_min"][o] for r in rs]) for o in OBSTACLES},
            "d_min_any": _stats([min(r["d_min"].values()) for r in rs]),
            "delta_max": {o: _stats([r["delta_max"][o] for r in rs]) for o in ("blue", "green")},
            "step_status_fraction": {s: (v / steps if steps else 0.0) for s, v in status.items()},
            "runs_with_infeasible_steps": sum(d["status_counts"].get("infeasible", 0) > 0 for d in ds),
            "fallback_steps": sum(d["fallback_steps"] for d in ds),
            "fallback_steps_lp_feasible": sum(d["fallback_steps_lp_feasible"] for d in ds),
            "fallback_lp_margin_max": max((d["fallback_lp_margin_max"] for d in ds), default=0.0),
        }
    return out


def claims(summary: dict[str, Any]) -> dict[str, Any]:
    """The paper's Table 3 claims, checked on our runs (pooled over scenarios)."""
    hc = summary.get("all", {}).get("hcbf")
    cb = summary.get("all", {}).get("cbf")
    out = {}
    if hc:
        out["hcbf_never_violates_red"] = {"holds": hc["violation"]["red"]["count"] == 0,
                                          "detail": f"red violated in {hc['violation']['red']['count']}/{hc['n']} hcbf runs"}
        lower = hc["violation"]["blue"]["count"] + hc["violation"]["green"]["count"]
        out["hcbf_violations_only_lower"] = {"holds": hc["violation"]["red"]["count"] == 0,
                                             "detail": f"red {hc['violation']['red']['count']} of {hc['n']} runs; "
                                                       f"blue+green {lower} of {2 * hc['n']} sphere-runs"}
    if cb:
        k = sum(cb["violation"][o]["count"] for o in OBSTACLES)
        out["cbf_violates_including_red"] = {"holds": cb["violation"]["red"]["count"] > 0,
                                             "detail": f"cbf violations: red {cb['violation']['red']['count']}, "
                                                       f"blue {cb['violation']['blue']['count']}, green "
                                                       f"{cb['violation']['green']['count']} of {cb['n']} runs (total {k})"}
    return out


def run(cfg: dict[str, Any], jobs: int | None = None) -> dict[str, Any]:
    ts = tasks(cfg)
    results = parallel_map(run_one, ts, jobs or cfg["jobs"], "table3 runs")
    rows = [r["row"] for r in results]
    details = [{"scenario": t["scenario"], "method": t["method"], "seed": t["seed"], **r["detail"]}
               for t, r in zip(ts, results)]
    return _assemble(rows, details, cfg["table3"])


def _assemble(rows: list[dict], details: list[dict], t3: dict[str, Any]) -> dict[str, Any]:
    summary = summarize(rows, details, float(t3["ci_level"]))
    return {
        "rows": rows,
        "summary": {
            "by_scenario": summary,
            "claims": claims(summary),
            "n_seeds": int(t3["seeds"]),
            "details": details,
            "paper": reference.table3_summary(),
            "config": t3,
        },
    }


def subset(result: dict[str, Any], seeds: int) -> dict[str, Any]:
    """The result restricted to the first ``seeds`` seeds (same runs: they are deterministic)."""
    t3 = dict(result["summary"]["config"])
    first = int(t3["first_seed"])
    keep = [i for i, r in enumerate(result["rows"]) if first <= r["seed"] < first + seeds]
    t3["seeds"] = int(seeds)
    return _assemble([result["rows"][i] for i in keep], [result["summary"]["details"][i] for i in keep], t3)


# -- rendering ---------------------------------------------------------------------------------
def _dmin_cell(row: dict) -> str:
    d = min(row["d_min"].values())
    flags = "".join(o[0].upper() for o in OBSTACLES if row["violated"][o])
    return f"**{d:.3f}** ✗{flags}" if flags else f"{d:.3f}"


def markdown(result: dict[str, Any], layout_rows: int = 10) -> str:
    rows = result["rows"]
    summ = result["summary"]["by_scenario"]
    cfg = result["summary"]["config"]
    scen = [s for s in reference.SCENARIOS if s in cfg["scenarios"]]
    idx = {(r["scenario"], r["method"], r["seed"]): r for r in rows}
    seeds = sorted({r["seed"] for r in rows})[:layout_rows]
    parts = [f"## Table 3 (ours): {len(seeds)} of {result['summary']['n_seeds']} seeds per scenario, paper layout\n\n",
             "d_min is the smallest surface distance (m) over the three spheres; **bold ✗X** marks a violated "
             "barrier (X = R/B/G), the paper's red cells. delta_max in the units of the CBF rows.\n\n"]
    header = ["seed"]
    for sc in scen:
        header += [f"CBF {sc} RMSE", "d_min"]
    for sc in scen:
        header += [f"HCBF {sc} RMSE", "d_min", "δmax blue", "δmax green"]
    table = []
    for s in seeds:
        line: list[Any] = [s]
        for sc in scen:
            r = idx.get((sc, "cbf", s))
            line += [fmt(r["rmse"], 4), _dmin_cell(r)] if r else ["", ""]
        for sc in scen:
            r = idx.get((sc, "hcbf", s))
            line += ([fmt(r["rmse"], 4), _dmin_cell(r), fmt(r["delta_max"]["blue"], 4), fmt(r["delta_max"]["green"], 4)]
                     if r else ["", "", "", ""])
        table.append(line)
    parts.append(md_table(header, table))
    parts.append(summary_markdown(result))
    return "".join(parts)


def summary_markdown(result: dict[str, Any]) -> str:
    """The summary over all seeds, the side-by-side with the paper, the fallback audit, the claims."""
    summ = result["summary"]["by_scenario"]
    cfg = result["summary"]["config"]
    scen = [s for s in reference.SCENARIOS if s in cfg["scenarios"]]
    parts: list[str] = []
    parts.append(f"\n## Summary over all {result['summary']['n_seeds']} seeds per scenario\n\n")
    level = int(round(100 * float(cfg["ci_level"])))
    parts.append(f"Violation rate = runs whose barrier went below -1 mm, with the {level} % Wilson interval.\n\n")
    header = ["scenario", "method", "n", "red viol.", "blue viol.", "green viol.", "RMSE mean", "RMSE median",
              "d_min red", "d_min blue", "d_min green", "δmax blue", "δmax green", "infeasible steps"]
    table = []
    for sc in [*scen, "all"]:
        for m in ("cbf", "hcbf"):
            s = summ.get(sc, {}).get(m)
            if not s:
                continue
            v = s["violation"]
            table.append([
                sc, m, s["n"],
                *[f"{v[o]['rate']:.2f} [{v[o]['ci'][0]:.2f}, {v[o]['ci'][1]:.2f}]" for o in OBSTACLES],
                fmt(s["rmse"]["mean"], 4), fmt(s["rmse"]["median"], 4),
                *[f"{s['d_min'][o]['mean']:.3f} / {s['d_min'][o]['median']:.3f}" for o in OBSTACLES],
                fmt(s["delta_max"]["blue"]["mean"], 4), fmt(s["delta_max"]["green"]["mean"], 4),
                f"{100 * s['step_status_fraction']['infeasible']:.2f} %",
            ])
    parts.append(md_table(header, table))
    parts.append("\nd_min cells: mean / median (m). δmax: mean over runs. Infeasible steps: the filter's "
                 "primary QP had no solution and it used its fallback.\n")
    fb = [(sc, m, summ[sc][m]) for sc in scen for m in ("cbf", "hcbf") if m in summ.get(sc, {})]
    n_fb = sum(s["fallback_steps"] for _, _, s in fb)
    n_sp = sum(s["fallback_steps_lp_feasible"] for _, _, s in fb)
    m_sp = max((s["fallback_lp_margin_max"] for _, _, s in fb), default=0.0)
    parts.append(f"\nAudit of the fallbacks: {n_fb} steps of these runs left the primary QP; an LP found the primary "
                 f"problem feasible in {n_sp} of them (spurious fallbacks"
                 + (f", largest LP margin {m_sp:.1e} m/s" if n_sp else "") + ").\n")
    details = result["summary"]["details"]
    for m in ("hcbf", "cbf"):
        red = [(r, d) for r, d in zip(result["rows"], details) if r["method"] == m and r["violated"]["red"]]
        if red:
            listed = ", ".join(f"{r['scenario']} seed {r['seed']} ({d['fallback_steps']} fallback steps, "
                               f"{d['fallback_steps_lp_feasible']} LP-feasible)" for r, d in red[:6])
            parts.append(f"\nRuns where `{m}` violated red: {len(red)}: {listed}{', ...' if len(red) > 6 else ''}.\n")
    parts.append(f"\n## Beside the paper (means: ours over {result['summary']['n_seeds']} seeds, the paper's over its "
                 "10 runs)\n\n")
    paper = result["summary"]["paper"]
    header = ["scenario", "method", "RMSE ours", "RMSE paper", "d_min ours (min over spheres)", "d_min paper",
              "δmax blue ours", "δmax blue paper", "δmax green ours", "δmax green paper"]
    table = []
    for sc in scen:
        for m in ("cbf", "hcbf"):
            s = summ.get(sc, {}).get(m)
            p = paper[sc][m]
            if not s:
                continue
            table.append([
                sc, m, fmt(s["rmse"]["mean"], 3), fmt(p["rmse_mean"], 3), fmt(s["d_min_any"]["mean"], 3),
                fmt(p["d_min_mean"], 3),
                fmt(s["delta_max"]["blue"]["mean"], 3) if m == "hcbf" else "", fmt(p.get("delta_max_blue_mean"), 3),
                fmt(s["delta_max"]["green"]["mean"], 3) if m == "hcbf" else "", fmt(p.get("delta_max_green_mean"), 3),
            ])
    parts.append(md_table(header, table))
    parts.append("\n## The paper's claims on our runs\n\n")
    for key, c in result["summary"]["claims"].items():
        parts.append(f"- `{key}`: {'holds' if c['holds'] else 'does not hold'} ({c['detail']})\n")
    return "".join(parts)


def csv_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for r, d in zip(result["rows"], result["summary"]["details"]):
        row = {"scenario": r["scenario"], "method": r["method"], "seed": r["seed"], "rmse": r["rmse"]}
        for o in OBSTACLES:
            row[f"d_min_{o}"] = r["d_min"][o]
        for o in ("blue", "green"):
            row[f"delta_max_{o}"] = r["delta_max"][o]
        for o in OBSTACLES:
            row[f"violated_{o}"] = int(r["violated"][o])
        for s in ("ok", "relaxed", "degraded", "infeasible"):
            row[f"steps_{s}"] = d["status_counts"].get(s, 0)
        out.append(row)
    return out


def figure(result: dict[str, Any]):
    import matplotlib.pyplot as plt

    summ = result["summary"]["by_scenario"]
    cfg = result["summary"]["config"]
    scen = [s for s in reference.SCENARIOS if s in cfg["scenarios"]]
    colors = {"red": "tab:red", "blue": "tab:blue", "green": "tab:green"}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    # (a) violation rates with CI
    ax = axes[0]
    width = 0.12
    xs = np.arange(len(scen))
    for j, m in enumerate(("cbf", "hcbf")):
        for k, o in enumerate(OBSTACLES):
            off = (j * 3 + k - 2.5) * width
            rates, lo, hi = [], [], []
            for sc in scen:
                v = summ.get(sc, {}).get(m, {}).get("violation", {}).get(o)
                rates.append(v["rate"] if v else np.nan)
                lo.append(v["rate"] - v["ci"][0] if v else 0)
                hi.append(v["ci"][1] - v["rate"] if v else 0)
            ax.bar(xs + off, rates, width, yerr=[lo, hi], capsize=2, color=colors[o],
                   alpha=0.45 if m == "cbf" else 0.95, hatch="//" if m == "cbf" else None,
                   label=f"{m} {o}")
    ax.set_xticks(xs, scen)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("violation rate (fraction of runs)")
    ax.set_title("Barrier violations per sphere (95 % Wilson CI)")
    ax.legend(fontsize=7, ncol=2)
    # (b) RMSE per run, ours vs paper
    ax = axes[1]
    rows = result["rows"]
    for j, m in enumerate(("cbf", "hcbf")):
        for i, sc in enumerate(scen):
            ours = [r["rmse"] for r in rows if r["scenario"] == sc and r["method"] == m]
            paper = [p[0] for p in (reference.TABLE3_CBF if m == "cbf" else reference.TABLE3_HCBF)[sc]]
            x = i + (j - 0.5) * 0.35
            ax.scatter(np.full(len(ours), x - 0.07), ours, s=12, color="k" if m == "hcbf" else "grey",
                       label=f"{m} ours" if i == 0 else None)
            ax.scatter(np.full(len(paper), x + 0.07), paper, s=12, marker="x",
                       color="tab:purple" if m == "hcbf" else "tab:orange", label=f"{m} paper" if i == 0 else None)
    ax.set_xticks(range(len(scen)), [f"{s}\n(cbf | hcbf)" for s in scen])
    ax.set_ylabel("tracking RMSE (m)")
    ax.set_title("Tracking RMSE per run")
    ax.legend(fontsize=7)
    # (c) d_min per sphere (hcbf and cbf)
    ax = axes[2]
    for j, m in enumerate(("cbf", "hcbf")):
        for k, o in enumerate(OBSTACLES):
            for i, sc in enumerate(scen):
                vals = [r["d_min"][o] for r in rows if r["scenario"] == sc and r["method"] == m]
                x = i + (j * 3 + k - 2.5) * 0.12
                ax.scatter(np.full(len(vals), x), vals, s=9, color=colors[o], marker="o" if m == "hcbf" else "^",
                           alpha=0.8, label=f"{m} {o}" if i == 0 else None)
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xticks(range(len(scen)), scen)
    ax.set_ylabel("d_min: smallest surface distance (m)")
    ax.set_title("d_min per sphere (▲ cbf, ● hcbf); < 0 = penetration")
    ax.legend(fontsize=7, ncol=2)
    fig.suptitle(f"Table 3: plain CBF vs hierarchical CBF, {result['summary']['n_seeds']} seeds per scenario")
    fig.tight_layout()
    return fig


def bundle(result: dict[str, Any], name: str = "table3") -> Bundle:
    b = Bundle()
    b.json[f"{name}.json"] = result
    b.text[f"{name}.csv"] = csv_text(csv_rows(result))
    b.text[f"{name}.md"] = markdown(result, int(result["summary"]["config"].get("layout_rows", 10)))
    b.png[f"{name}.png"] = figure_png(figure(result))
    return b
