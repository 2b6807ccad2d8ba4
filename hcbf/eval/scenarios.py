"""Scenarios of our own where priority matters: a head sweep, a person leaning in with both
hands, a squeeze between two people (issue 12), for every method and two set-ups.

The arm tracks the Table 3 task (``circle_xy`` around [0.45, 0, 0.45], r 0.1 m) while body-part
spheres move on scripted waypoints (``shared.motion.Waypoints``), each seed shifting every
waypoint by up to ``jitter`` m (uniform, per part) so a cell is several distinct runs:

* ``head_sweep``: a head (priority 0) sweeps across the front of the workspace and back; a hand
  (priority 1) rests at the table edge next to the tool, where dodging the head pushes the arm.
* ``leaning``: a person leans in (head, priority 0) and reaches in with both hands from both
  sides (right hand priority 1, left hand priority 2), holding near the tool.
* ``squeeze``: two people on either side, heads (both priority 0) close in and stop, their near
  hands (priority 1) reach further in: the arm is squeezed between them.

Set-ups (``setups`` in the config): ``paper`` (the paper's sphere geometry, ideal perception,
epsilon 0, velocity-level barrier) and ``fr3_hand`` (the services' capsule geometry, epsilon
0.02, a 30 Hz camera with ``latency_s`` and ``noise_m`` and the reaction-time margin, the
services' acceleration-aware barrier on level 0). A set-up's ``safety`` is merged over the
scenario section's. Weights are the paper's (beta 500 /
250 against performance 200), the measurement the issue starts from. Reported per (scenario,
set-up, method) and body part: runs with a violated barrier, the smallest barrier value h over
the runs (m), the smallest distance to the real surface (Franka's coarse model + hand), RMSE.
The motions are designed by us: what they show is how each method ranks the parts under the
same pressure, not how often a real person would cause it.
"""

from __future__ import annotations

import copy
import statistics
from typing import Any

import numpy as np

from hcbf.eval.output import Bundle, csv_text, fmt, md_table
from services.safety.params import filter_config
from hcbf.eval.progress import parallel_map

SCENARIOS: dict[str, list[dict[str, Any]]] = {
    "head_sweep": [
        {"name": "head", "priority": 0, "radius": 0.12,
         "points": [[0, 0.70, -0.70, 0.55], [1, 0.70, -0.70, 0.55], [5, 0.66, 0.45, 0.55], [6, 0.66, 0.45, 0.55],
                    [10, 0.70, -0.60, 0.55], [15, 0.70, -0.60, 0.55]]},
        {"name": "hand", "priority": 1, "radius": 0.06,
         "points": [[0, 0.62, -0.20, 0.38], [15, 0.62, -0.20, 0.38]]},
    ],
    "leaning": [
        {"name": "head", "priority": 0, "radius": 0.12,
         "points": [[0, 1.05, 0.0, 0.80], [2, 1.05, 0.0, 0.80], [5, 0.78, 0.0, 0.65], [11, 0.78, 0.0, 0.65],
                    [14, 1.0, 0.0, 0.8], [15, 1.0, 0.0, 0.8]]},
        {"name": "right_hand", "priority": 1, "radius": 0.06,
         "points": [[0, 0.80, -0.45, 0.35], [3, 0.80, -0.45, 0.35], [6, 0.58, -0.16, 0.44], [12, 0.58, -0.16, 0.44],
                    [14, 0.8, -0.45, 0.35], [15, 0.8, -0.45, 0.35]]},
        {"name": "left_hand", "priority": 2, "radius": 0.06,
         "points": [[0, 0.80, 0.45, 0.35], [4, 0.80, 0.45, 0.35], [7, 0.58, 0.16, 0.44], [12, 0.58, 0.16, 0.44],
                    [14, 0.8, 0.45, 0.35], [15, 0.8, 0.45, 0.35]]},
    ],
    "squeeze": [
        {"name": "head_a", "priority": 0, "radius": 0.12,
         "points": [[0, 0.45, -1.0, 0.65], [2, 0.45, -1.0, 0.65], [6, 0.45, -0.42, 0.62], [12, 0.45, -0.42, 0.62],
                    [15, 0.45, -0.9, 0.65]]},
        {"name": "head_b", "priority": 0, "radius": 0.12,
         "points": [[0, 0.45, 1.0, 0.65], [2, 0.45, 1.0, 0.65], [6, 0.45, 0.42, 0.62], [12, 0.45, 0.42, 0.62],
                    [15, 0.45, 0.9, 0.65]]},
        {"name": "hand_a", "priority": 1, "radius": 0.06,
         "points": [[0, 0.55, -0.80, 0.40], [3, 0.55, -0.80, 0.40], [7, 0.52, -0.20, 0.45], [12, 0.52, -0.20, 0.45],
                    [15, 0.55, -0.8, 0.4]]},
        {"name": "hand_b", "priority": 1, "radius": 0.06,
         "points": [[0, 0.55, 0.80, 0.40], [3, 0.55, 0.80, 0.40], [7, 0.52, 0.20, 0.45], [12, 0.52, 0.20, 0.45],
                    [15, 0.55, 0.8, 0.4]]},
    ],
}


def setup_safety(cfg: dict[str, Any], setup: str) -> dict[str, Any]:
    """The safety section a set-up's runs use: the scenarios' section, the set-up's own over it,
    and its epsilon."""
    s = cfg["setups"][setup]
    return copy.deepcopy(cfg["safety"]) | copy.deepcopy(s.get("safety") or {}) | {"epsilon": float(s["epsilon"])}


def scenario_for(name: str, setup: str, seed: int, cfg: dict[str, Any]):
    """The ``Scenario`` of one run (motions jittered by the seed)."""
    from services.scenario import DEFAULT_TRAJECTORY, parse_scenario

    rng = np.random.default_rng(np.random.SeedSequence([seed, sorted(SCENARIOS).index(name)]))
    obstacles = []
    for part in SCENARIOS[name]:
        shift = rng.uniform(-cfg["jitter"], cfg["jitter"], size=3)
        points = [[p[0], *(np.array(p[1:]) + shift).tolist()] for p in part["points"]]
        obstacles.append({"name": part["name"], "priority": part["priority"], "radius": part["radius"],
                          "motion": {"type": "waypoints", "points": points}})
    s = cfg["setups"][setup]
    raw = {
        "name": f"{name}/{setup}",
        "duration": float(cfg["duration"]),
        "dt": float(cfg["dt"]),
        "trajectory": dict(DEFAULT_TRAJECTORY),
        "obstacles": obstacles,
        "safety": setup_safety(cfg, setup),
        "robot": {"geometry": s["geometry"]},
        "perception": copy.deepcopy(s.get("perception") or {}),
        "seed": int(seed),
    }
    return parse_scenario(raw, raw["name"])


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    from hcbf.sim import run_simulation

    sc = scenario_for(task["scenario"], task["setup"], task["seed"], task["cfg"])
    res = run_simulation(sc, task["method"], seed=task["seed"])
    return {
        "scenario": task["scenario"], "setup": task["setup"], "method": task["method"], "seed": task["seed"],
        "rmse": float(res.rmse),
        "parts": {o["name"]: {"priority": o["priority"], "h_min": o["h_min"], "d_min_reference": o["d_min_reference"],
                              "violated": o["violated"]} for o in res.obstacles},
        "status_counts": dict(res.status_counts),
        "steps": int(res.steps),
    }


def tasks(cfg: dict[str, Any]) -> list[dict[str, Any]]:
    return [{"scenario": n, "setup": s, "method": m, "seed": k, "cfg": cfg}
            for n in cfg["names"] for s in cfg["setups"] for m in cfg["methods"]
            for k in range(int(cfg["first_seed"]), int(cfg["first_seed"]) + int(cfg["seeds"]))]


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for r in rows:
        out.setdefault(r["scenario"], {}).setdefault(r["setup"], {}).setdefault(r["method"], []).append(r)
    summary: dict[str, Any] = {}
    for n, by_setup in out.items():
        for s, by_method in by_setup.items():
            for m, rs in by_method.items():
                parts = {}
                for p in rs[0]["parts"]:
                    parts[p] = {
                        "priority": rs[0]["parts"][p]["priority"],
                        "violated_runs": sum(r["parts"][p]["violated"] for r in rs),
                        "h_min": min(r["parts"][p]["h_min"] for r in rs),
                        "h_min_mean": statistics.fmean(r["parts"][p]["h_min"] for r in rs),
                        "d_ref_min": min(r["parts"][p]["d_min_reference"] for r in rs),
                    }
                steps = sum(r["steps"] for r in rs)
                status = {k: sum(r["status_counts"].get(k, 0) for r in rs) / steps
                          for k in ("ok", "relaxed", "degraded", "infeasible")}
                summary.setdefault(n, {}).setdefault(s, {})[m] = {
                    "n": len(rs), "parts": parts, "rmse_mean": statistics.fmean(r["rmse"] for r in rs),
                    "status_fraction": status,
                }
    return summary


def run(cfg: dict[str, Any], jobs: int | None = None) -> dict[str, Any]:
    c = cfg["scenarios"]
    rows = parallel_map(run_one, tasks(c), jobs or cfg["jobs"], "scenarios runs")
    return {"rows": rows, "summary": summarize(rows), "config": c}


def markdown(result: dict[str, Any]) -> str:
    cfg = result["config"]
    parts = [f"## Scenarios of our own: {', '.join(cfg['names'])} ({cfg['seeds']} runs per cell)\n\n",
             "Per body part: runs with a violated barrier (h < -1 mm) / runs, then the smallest h over the runs "
             "(m; the filter's geometry and epsilon) and the smallest distance to the real robot surface "
             "(Franka's coarse capsules + hand, m). Priority in brackets (0 = strict).\n\n"]
    summ = result["summary"]
    for n in cfg["names"]:
        for s in cfg["setups"]:
            by_m = summ.get(n, {}).get(s, {})
            if not by_m:
                continue
            names = list(next(iter(by_m.values()))["parts"])
            header = ["method", *[f"{p} ({by_m[next(iter(by_m))]['parts'][p]['priority']})" for p in names],
                      "RMSE mean", "relaxed / degraded / infeasible steps"]
            table = []
            for m in cfg["methods"]:
                x = by_m.get(m)
                if not x:
                    continue
                cells = [f"{x['parts'][p]['violated_runs']}/{x['n']}; h {x['parts'][p]['h_min']:+.3f}; "
                         f"real {x['parts'][p]['d_ref_min']:+.3f}" for p in names]
                st = x["status_fraction"]
                table.append([m, *cells, fmt(x["rmse_mean"], 4),
                              f"{100 * st['relaxed']:.1f} / {100 * st['degraded']:.1f} / {100 * st['infeasible']:.1f} %"])
            per = cfg["setups"][s]
            aware = filter_config(setup_safety(cfg, s)).acceleration_aware  # what the runs used
            barrier = (f"acceleration-aware on level(s) {sorted(int(k) for k, v in aware.items() if v)}"
                       if any(aware.values()) else "velocity-level barrier")
            parts.append(f"\n### {n}, set-up `{s}` (geometry {per['geometry']}, epsilon {per['epsilon']}, perception "
                         f"{per.get('perception') or 'ideal'}, {barrier})\n\n")
            parts.append(md_table(header, table))
    return "".join(parts)


def csv_rows(result: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for r in result["rows"]:
        for p, v in r["parts"].items():
            out.append({"scenario": r["scenario"], "setup": r["setup"], "method": r["method"], "seed": r["seed"],
                        "part": p, "priority": v["priority"], "h_min": v["h_min"],
                        "d_min_reference": v["d_min_reference"], "violated": int(v["violated"]), "rmse": r["rmse"]})
    return out


def bundle(result: dict[str, Any], name: str = "scenarios") -> Bundle:
    b = Bundle()
    b.json[f"{name}.json"] = result
    b.text[f"{name}.csv"] = csv_text(csv_rows(result))
    b.text[f"{name}.md"] = markdown(result)
    return b
