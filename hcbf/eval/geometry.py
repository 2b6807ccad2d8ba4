"""The barrier geometry against the real robot: ``paper`` spheres vs ``fr3_hand`` capsules.

Two experiments (``hcbf eval geometry``; issue 9's evidence):

* **Table 3's scenarios** (Table 2 people, hierarchical filter) with the filter's geometry
  ``paper`` (epsilon 0, the paper's set-up) and ``fr3_hand`` (epsilon 0.02, the services'
  set-up). Reported per run: the smallest surface distance of each sphere to the *real robot*
  (Franka's coarse capsule model of the FR3 + hand, ``d_min_reference``, whatever geometry the
  filter used), contact with it (d < 0), tracking RMSE and the filter's statuses.
* **A fast hand approach** (``hcbf/scenarios/fast_hand.yaml``: 1.5 m/s, strict priority, a
  30 Hz camera with ``latency_s`` late frames) with the margin rules ``reaction`` (wave 2:
  extrapolate + inflate by v_h T_r), ``legacy`` (0 below 0.1 s of age, then v_h * age) and
  ``none``: the smallest real-surface distance and the margin used.

Every number in the Markdown comes from this run (``--config`` can change seeds and the list).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np

from hcbf.eval.output import Bundle, csv_text
from hcbf.eval.progress import parallel_map

FAST_HAND = Path(__file__).resolve().parents[1] / "scenarios" / "fast_hand.yaml"
GEOMETRIES = {"paper": 0.0, "fr3_hand": 0.02}  # geometry -> epsilon it runs with
OBSTACLES = ("red", "blue", "green")


def _table_run(task: dict[str, Any]) -> dict[str, Any]:
    from hcbf.eval.common import table2_scenario
    from hcbf.sim import run_simulation
    from shared.robot.model import RobotModel

    cfg = task["cfg"]
    scenario = table2_scenario(task["scenario"], task["seed"], cfg)
    scenario.safety = dict(scenario.safety, epsilon=GEOMETRIES[task["geometry"]])
    res = run_simulation(scenario, "hcbf", seed=task["seed"], model=RobotModel(geometry=task["geometry"]))
    ob = {o["name"]: o for o in res.obstacles}
    # Table 2 places the spheres clear of the paper's spheres only: some start touching the real arm.
    from hcbf.sim import reference_model

    starts = np.array([o.motion["start"] for o in scenario.obstacles])
    radii = np.array([o.radius for o in scenario.obstacles])
    d0 = reference_model().compute(scenario.q0).geometry.surface_distance(starts, radii).min(axis=1)
    return {
        "scenario": task["scenario"], "seed": task["seed"], "geometry": task["geometry"], "rmse": res.rmse,
        "d_real": {n: ob[n]["d_min_reference"] for n in OBSTACLES},
        "d_model": {n: ob[n]["d_min"] for n in OBSTACLES},
        "status_counts": dict(res.status_counts), "steps": res.steps,
        "d_real_start": {o.name: float(d) for o, d in zip(scenario.obstacles, d0)},
    }


def _fast_run(task: dict[str, Any]) -> dict[str, Any]:
    from hcbf.sim import run_simulation
    from services.scenario import load_scenario

    scenario = load_scenario(str(FAST_HAND))
    scenario.perception = dict(scenario.perception, latency_s=task["latency_s"], margin=task["margin"])
    res = run_simulation(scenario, "hcbf")
    o = res.obstacles[0]
    return {"latency_s": task["latency_s"], "margin": task["margin"], "d_real": o["d_min_reference"],
            "margin_max": o["margin_max"], "status_counts": dict(res.status_counts)}


def run(cfg: dict[str, Any]) -> dict[str, Any]:
    g = cfg.get("geometry") or {}
    t3 = copy.deepcopy(cfg["table3"])
    seeds = int(g.get("seeds", 10))
    tasks = [{"cfg": t3, "scenario": s, "seed": seed, "geometry": geo}
             for s in t3["scenarios"] for seed in range(seeds) for geo in GEOMETRIES]
    rows = parallel_map(_table_run, tasks, int(cfg.get("jobs", 2)), "geometry: table 3")
    fast_tasks = [{"latency_s": lat, "margin": m} for lat in g.get("fast_hand_latencies", [0.05, 0.1])
                  for m in ("reaction", "legacy", "none")]
    fast = parallel_map(_fast_run, fast_tasks, int(cfg.get("jobs", 2)), "geometry: fast hand")
    return {"config": {"seeds": seeds, "table3": t3, "geometries": GEOMETRIES}, "runs": rows, "fast_hand": fast,
            "summary": summarise(rows)}


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        for geo in GEOMETRIES:
            sel = [r for r in rows if r["scenario"] == scenario and r["geometry"] == geo]
            if not sel:
                continue
            entry: dict[str, Any] = {"scenario": scenario, "geometry": geo, "runs": len(sel),
                                     "rmse_mean": float(np.mean([r["rmse"] for r in sel]))}
            for n in OBSTACLES:
                d = np.array([r["d_real"][n] for r in sel])
                entry[f"{n}_contact_runs"] = int((d < 0).sum())
                entry[f"{n}_d_real_median"] = float(np.median(d))
                entry[f"{n}_d_real_min"] = float(d.min())
            entry["starts_in_contact"] = sum(any(v < 0 for v in r["d_real_start"].values()) for r in sel)
            steps = sum(r["steps"] for r in sel)
            for status in ("relaxed", "degraded", "infeasible"):
                entry[f"{status}_pct"] = 100.0 * sum(r["status_counts"].get(status, 0) for r in sel) / steps
            out.append(entry)
    return out


def markdown(result: dict[str, Any]) -> str:
    seeds = result["config"]["seeds"]
    lines = [
        f"### Table 3's scenarios with the filter's geometry `paper` vs `fr3_hand` ({seeds} seeds each, hierarchical)",
        "",
        "Distances are to the real robot's surface (Franka's coarse FR3 + hand model), not to the "
        "filter's own model; a contact run is one where that distance went below 0.",
        "",
        "| scenario | geometry | contact runs red / blue / green | median d_min red / blue / green (m) "
        "| worst red (m) | RMSE (m) | relaxed / degraded / infeasible steps | runs starting in contact |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in result["summary"]:
        lines.append(
            f"| {e['scenario']} | `{e['geometry']}` | {e['red_contact_runs']} / {e['blue_contact_runs']} / "
            f"{e['green_contact_runs']} of {e['runs']} | {e['red_d_real_median']:.3f} / "
            f"{e['blue_d_real_median']:.3f} / {e['green_d_real_median']:.3f} | {e['red_d_real_min']:.3f} | "
            f"{e['rmse_mean']:.4f} | {e['relaxed_pct']:.0f} % / {e['degraded_pct']:.1f} % / {e['infeasible_pct']:.1f} % | "
            f"{e['starts_in_contact']} |"
        )
    lines += [
        "",
        "### A fast hand (1.5 m/s, strict) seen by a 30 Hz camera: margin rules",
        "",
        "| latency | margin rule | d_min to the real surface (m) | largest margin used (m) | infeasible steps |",
        "|---|---|---|---|---|",
    ]
    for f in result["fast_hand"]:
        lines.append(f"| {f['latency_s'] * 1000:.0f} ms | `{f['margin']}` | {f['d_real']:.3f} | {f['margin_max']:.3f} | "
                     f"{f['status_counts'].get('infeasible', 0)} |")
    return "\n".join(lines) + "\n"


def csv_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for r in result["runs"]:
        rows.append({"scenario": r["scenario"], "seed": r["seed"], "geometry": r["geometry"], "rmse": r["rmse"],
                     **{f"d_real_{n}": r["d_real"][n] for n in OBSTACLES}})
    return rows


def bundle(result: dict[str, Any], name: str = "geometry") -> Bundle:
    b = Bundle()
    b.json[f"{name}.json"] = result
    b.text[f"{name}.csv"] = csv_text(csv_rows(result))
    b.text[f"{name}.md"] = markdown(result)
    return b
