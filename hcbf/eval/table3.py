"""Table 3: plain CBF vs hierarchical CBF (and the lexicographic mode) in Easy / Medium / Hard.

Each run is ``hcbf.sim.run_simulation`` on ``builtin_scenario(scenario, seed)`` (three spheres
red / blue / green at priorities 0 / 1 / 2 chasing the end effector with Eq. 17) with the
``table3`` section of the eval config; every method sees the same seeds (paired runs). A run
reports the tracking RMSE, ``d_min`` per sphere (smallest surface distance to any robot
sphere), ``d_centre`` per sphere (smallest centre-to-centre distance, the quantity the paper's
d_min column seems to be), ``delta_max`` of blue and green (the largest relaxation the filter
used), whether each sphere's barrier went below ``-hcbf.sim.VIOLATION_TOLERANCE``
(``violated``), and, from a per-step LP audit, in how many steps a level-0 row was violated
although an LP finds every level-0 row satisfiable in the same joint box (``red_violated_feasible``:
the strict level given up when it need not be).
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
    from hcbf.eval.common import fr3_model, geometry_model, table2_scenario
    from hcbf.sim import run_simulation

    cfg = task["cfg"]
    scenario = table2_scenario(task["scenario"], task["seed"], cfg)
    model = geometry_model(cfg["geometry"]) if cfg.get("geometry") else fr3_model(cfg.get("link_radii"))
    audit = _FallbackAudit(model, scenario, task["method"], names=[o.name for o in scenario.obstacles])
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
        "d_centre": {n: float(audit.centre_min[n]) for n in OBSTACLES},
        "red_violated_feasible": int(audit.strict_violated_feasible),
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
        "strict_violated_steps": audit.strict_violated,
        "solve_us": dict(res.solve_us),
        "stages": dict(audit.stages),
    }
    return {"row": row, "detail": detail}


class _FallbackAudit:
    """``on_step`` check: is a cycle the filter could not solve with its primary QP really infeasible?

    For every step that ended in a fallback stage, an LP (HiGHS) tests whether the primary
    problem's strict rows (all rows for ``cbf``, the priority-0 rows for ``hcbf``; Table 3 sets
    no caps) fit in the same joint box. A feasible LP means the fallback was spurious.

    Every step is also checked for the issue-12 target: a level-0 row violated (by more than the
    filter's check tolerance) by the command while an LP finds all level-0 rows satisfiable in the
    box (``strict_violated_feasible``). The rows are the filter's own (``cycle_rows``, with the
    acceleration-aware barrier where configured, from the state the filter saw).
    """

    #: A row counts as violated by the command beyond this (m/s; the filter's check tolerance).
    ROW_TOLERANCE = 1e-5
    #: An LP margin above this counts as feasible for the target (clearly, not marginally).
    TARGET_MARGIN = 1e-6

    def __init__(self, model, scenario, method: str, names: list[str] | None = None) -> None:
        from collections import Counter

        from services.safety.step import SafetyStep

        self.model = model
        self.step = SafetyStep(model, scenario.filter_config(mode=method))
        self.method = method
        self.dt = scenario.dt
        self.q = np.asarray(scenario.q0, dtype=float).copy()
        self.dq = np.zeros(model.n)
        self.kin = model.compute(self.q)
        self.fallbacks = 0
        self.feasible = 0
        self.margin_max = 0.0  # largest LP margin among the spurious fallbacks (m/s)
        self.strict_violated = 0  # steps whose command violated a level-0 row
        self.strict_violated_feasible = 0  # ... while the level-0 rows were LP-feasible
        self.names = list(names or [])
        self.centre_min = {n: np.inf for n in self.names}
        self.stages: Counter = Counter()

    def __call__(self, rec) -> None:
        from hcbf.eval.coverage import FEASIBLE_MARGIN, lp_margin

        kin = self.kin  # the state the filter saw
        obs = rec.seen if rec.seen is not None else rec.obstacles  # ... and the obstacles it saw
        self.stages[rec.result.stage] += 1
        rows = level = None
        lo = hi = None
        if rec.result.stage not in ("fast", "primary", "lexicographic"):
            rows, level = self.step.cycle_rows(kin.geometry, obs, self.dq)
            lo, hi = self.step.bounds(self.q, self.dq, self.dt)
            strict = np.ones(len(rows.lower), bool) if self.method == "cbf" else level == 0
            strict &= rows.actuated
            self.fallbacks += 1
            margin = lp_margin(rows.C[strict], rows.lower[strict], lo, hi)
            if margin >= FEASIBLE_MARGIN:
                self.feasible += 1
                self.margin_max = max(self.margin_max, margin)
        if rec.result.stage != "fast":
            if rows is None:
                rows, level = self.step.cycle_rows(kin.geometry, obs, self.dq)
                lo, hi = self.step.bounds(self.q, self.dq, self.dt)
            red = (level == 0) & rows.actuated
            if red.any() and (rows.lower[red] - rows.C[red] @ rec.qdot_safe).max() > self.ROW_TOLERANCE:
                self.strict_violated += 1
                if lp_margin(rows.C[red], rows.lower[red], lo, hi) > self.TARGET_MARGIN:
                    self.strict_violated_feasible += 1
        self.q = rec.q.copy()
        self.dq = rec.dq.copy()
        self.kin = rec.kin if rec.kin is not None else self.model.compute(self.q)
        if self.names:
            truth = rec.obstacles  # centre distances of the real spheres
            d = np.linalg.norm(self.kin.sphere_positions[None, :, :] - truth.positions[:, None, :], axis=2).min(axis=1)
            for n, v in zip(truth.names, d.tolist()):
                if n in self.centre_min:
                    self.centre_min[n] = min(self.centre_min[n], v)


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
            "d_centre": {o: _stats([r["d_centre"][o] for r in rs if "d_centre" in r]) for o in OBSTACLES},
            "d_centre_any": _stats([min(r["d_centre"].values()) for r in rs if "d_centre" in r]),
            "red_violated_feasible_steps": sum(r.get("red_violated_feasible", 0) for r in rs),
            "red_violated_feasible_runs": sum(r.get("red_violated_feasible", 0) > 0 for r in rs),
            "strict_violated_steps": sum(d.get("strict_violated_steps", 0) for d in ds),
            "stage_steps": _sum_counts([d.get("stages", {}) for d in ds]),
            "solve_us_median_mean": _stats([d["solve_us"]["median"] for d in ds if "solve_us" in d])["mean"],
            "solve_us_p99_max": max((d["solve_us"]["p99"] for d in ds if "solve_us" in d), default=float("nan")),
        }
    return out


def _sum_counts(counts: list[dict[str, int]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in counts:
        for k, v in c.items():
            out[k] = out.get(k, 0) + int(v)
    return dict(sorted(out.items()))


def methods_of(result: dict[str, Any]) -> list[str]:
    """The methods of a result, in the config's order."""
    present = {r["method"] for r in result["rows"]}
    return [m for m in result["summary"]["config"]["methods"] if m in present]


def paired(rows: list[dict], method: str) -> list[tuple[dict, dict]]:
    """``(run of method, run of cbf)`` for every (scenario, seed) both ran (paired runs)."""
    by = {(r["scenario"], r["seed"], r["method"]): r for r in rows}
    return [(r, by[(k[0], k[1], "cbf")]) for k, r in by.items() if k[2] == method and (k[0], k[1], "cbf") in by]


def targets(rows: list[dict], level: float = 0.95) -> dict[str, Any]:
    """Issue 12's targets for every method against the plain CBF on the same (scenario, seed):

    * ``red_violated_feasible_steps``: steps where a red row was violated although an LP finds
      the red rows satisfiable (target 0);
    * ``red_kept_where_cbf_violated``: of the runs where cbf violated red, how many kept it;
    * where cbf kept red: blue / green violated runs and the deepest violation (m), method vs cbf
      (target: no more often, by no more);
    * the paired RMSE difference to cbf."""
    methods = sorted({r["method"] for r in rows})
    out: dict[str, Any] = {}
    for m in methods:
        pairs = paired(rows, m)
        if not pairs:
            continue
        cbf_red = [(a, c) for a, c in pairs if c["violated"]["red"]]
        cbf_kept = [(a, c) for a, c in pairs if not c["violated"]["red"]]
        lower = {}
        for o in ("blue", "green"):
            def depth(r, o=o):
                return max(0.0, -r["d_min"][o])
            lower[o] = {
                "method_runs": sum(a["violated"][o] for a, _ in cbf_kept),
                "cbf_runs": sum(c["violated"][o] for _, c in cbf_kept),
                "method_depth_max": max((depth(a) for a, _ in cbf_kept if a["violated"][o]), default=0.0),
                "cbf_depth_max": max((depth(c) for _, c in cbf_kept if c["violated"][o]), default=0.0),
            }
        out[m] = {
            "n": len(pairs),
            "red_violated_runs": sum(a["violated"]["red"] for a, _ in pairs),
            "red_violated_feasible_steps": sum(a.get("red_violated_feasible", 0) for a, _ in pairs),
            "red_violated_feasible_runs": sum(a.get("red_violated_feasible", 0) > 0 for a, _ in pairs),
            "cbf_red_violated_runs": len(cbf_red),
            "red_kept_where_cbf_violated": sum(not a["violated"]["red"] for a, _ in cbf_red),
            "cbf_kept_red_runs": len(cbf_kept),
            "lower_where_cbf_kept_red": lower,
            "rmse_mean": float(np.mean([a["rmse"] for a, _ in pairs])),
            "rmse_minus_cbf": metrics.paired_difference([a["rmse"] for a, _ in pairs], [c["rmse"] for _, c in pairs],
                                                        level),
        }
    return out


def targets_markdown(result: dict[str, Any], title: str = "Issue 12 targets (every method vs the plain CBF, paired runs)") -> str:
    t = targets(result["rows"], float(result["summary"]["config"]["ci_level"]))
    header = ["method", "runs", "red violated (runs)", "red violated while LP-feasible (steps / runs)",
              "red kept where cbf violated it", "blue viol. where cbf kept red (method / cbf)",
              "green viol. (method / cbf)", "deepest blue (m, method / cbf)", "deepest green (m, method / cbf)",
              "RMSE mean", "RMSE - cbf (mean, 95 % CI)"]
    table = []
    for m in methods_of(result):
        if m not in t:
            continue
        x = t[m]
        lw = x["lower_where_cbf_kept_red"]
        d = x["rmse_minus_cbf"]
        table.append([
            m, x["n"], x["red_violated_runs"], f"{x['red_violated_feasible_steps']} / {x['red_violated_feasible_runs']}",
            f"{x['red_kept_where_cbf_violated']} of {x['cbf_red_violated_runs']}",
            f"{lw['blue']['method_runs']} / {lw['blue']['cbf_runs']} (of {x['cbf_kept_red_runs']})",
            f"{lw['green']['method_runs']} / {lw['green']['cbf_runs']}",
            f"{lw['blue']['method_depth_max']:.3f} / {lw['blue']['cbf_depth_max']:.3f}",
            f"{lw['green']['method_depth_max']:.3f} / {lw['green']['cbf_depth_max']:.3f}",
            fmt(x["rmse_mean"], 4),
            "0" if m == "cbf" else f"{d['mean']:+.4f} [{d['ci'][0]:+.4f}, {d['ci'][1]:+.4f}]",
        ])
    return f"\n### {title}\n\n" + md_table(header, table)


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
        for m in methods_of(result):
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
    fb = [(sc, m, summ[sc][m]) for sc in scen for m in methods_of(result) if m in summ.get(sc, {})]
    n_fb = sum(s["fallback_steps"] for _, _, s in fb)
    n_sp = sum(s["fallback_steps_lp_feasible"] for _, _, s in fb)
    m_sp = max((s["fallback_lp_margin_max"] for _, _, s in fb), default=0.0)
    parts.append(f"\nAudit of the fallbacks: {n_fb} steps of these runs left the primary QP; an LP found the primary "
                 f"problem feasible in {n_sp} of them (spurious fallbacks"
                 + (f", largest LP margin {m_sp:.1e} m/s" if n_sp else "") + ").\n")
    details = result["summary"]["details"]
    for m in methods_of(result):
        red = [(r, d) for r, d in zip(result["rows"], details) if r["method"] == m and r["violated"]["red"]]
        if red:
            listed = ", ".join(f"{r['scenario']} seed {r['seed']} ({d['fallback_steps']} fallback steps, "
                               f"{d['fallback_steps_lp_feasible']} LP-feasible)" for r, d in red[:6])
            parts.append(f"\nRuns where `{m}` violated red: {len(red)}: {listed}{', ...' if len(red) > 6 else ''}.\n")
    parts.append(f"\n## Beside the paper (means: ours over {result['summary']['n_seeds']} seeds, the paper's over its "
                 "10 runs)\n\n")
    paper = result["summary"]["paper"]
    header = ["scenario", "method", "RMSE ours", "RMSE paper", "d_min ours (min over spheres)",
              "centre distance ours (min over spheres)", "d_min paper",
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
                fmt(s["d_centre_any"]["mean"], 3), fmt(p["d_min_mean"], 3),
                fmt(s["delta_max"]["blue"]["mean"], 3) if m == "hcbf" else "", fmt(p.get("delta_max_blue_mean"), 3),
                fmt(s["delta_max"]["green"]["mean"], 3) if m == "hcbf" else "", fmt(p.get("delta_max_green_mean"), 3),
            ])
    parts.append(md_table(header, table))
    parts.append("\nThe centre distance is the smallest distance between a sphere's centre and a robot link sphere's "
                 "centre; it is positive even in contact (radii 0.05-0.1 m plus 0.06-0.09 m), like the paper's d_min, "
                 "which the text does not define.\n")
    parts.append(targets_markdown(result))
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
        for o in OBSTACLES:
            row[f"d_centre_{o}"] = r.get("d_centre", {}).get(o, float("nan"))
        row["red_violated_feasible_steps"] = r.get("red_violated_feasible", 0)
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
    methods = methods_of(result)
    width = 0.8 / (3 * len(methods))
    for j, m in enumerate(methods):
        for k, o in enumerate(OBSTACLES):
            off = (j * 3 + k - (3 * len(methods) - 1) / 2) * width
            rates, lo, hi = [], [], []
            for sc in scen:
                v = summ.get(sc, {}).get(m, {}).get("violation", {}).get(o)
                rates.append(v["rate"] if v else np.nan)
                lo.append(v["rate"] - v["ci"][0] if v else 0)
                hi.append(v["ci"][1] - v["rate"] if v else 0)
            ax.bar(xs + off, rates, width, yerr=[lo, hi], capsize=2, color=colors[o],
                   alpha=0.45 if m == "cbf" else 0.95, hatch={"cbf": "//", "lexicographic": ".."}.get(m),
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
    marker = {"cbf": "^", "hcbf": "o", "lexicographic": "s"}
    for j, m in enumerate(methods):
        for k, o in enumerate(OBSTACLES):
            for i, sc in enumerate(scen):
                vals = [r["d_min"][o] for r in rows if r["scenario"] == sc and r["method"] == m]
                x = i + (j * 3 + k - (3 * len(methods) - 1) / 2) * (0.8 / (3 * len(methods)))
                ax.scatter(np.full(len(vals), x), vals, s=9, color=colors[o], marker=marker.get(m, "x"),
                           alpha=0.8, label=f"{m} {o}" if i == 0 else None)
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xticks(range(len(scen)), scen)
    ax.set_ylabel("d_min: smallest surface distance (m)")
    ax.set_title("d_min per sphere (▲ cbf, ● hcbf, ■ lexicographic); < 0 = penetration")
    ax.legend(fontsize=7, ncol=2)
    fig.suptitle(f"Table 3: {', '.join(methods)}, {result['summary']['n_seeds']} seeds per scenario")
    fig.tight_layout()
    return fig


def bundle(result: dict[str, Any], name: str = "table3") -> Bundle:
    b = Bundle()
    b.json[f"{name}.json"] = result
    b.text[f"{name}.csv"] = csv_text(csv_rows(result))
    b.text[f"{name}.md"] = markdown(result, int(result["summary"]["config"].get("layout_rows", 10)))
    b.png[f"{name}.png"] = figure_png(figure(result))
    return b
