"""A fast hand against the margin rules (issues 9 and 12), from ``hcbf/scenarios/fast_hand.yaml``.

The arm holds its pose (the Franka Hand near x = 0.47 m); a hand sphere (priority 0, r 0.05 m)
shoots in along -x at ``speed`` from x = 1.05 m and stops at ``stop_x``. A 30 Hz camera delivers
it ``latency`` s late. The filter sees it through one margin rule:

* ``legacy``: no margin while the frame is younger than 0.1 s, then ``v_h * age`` (the old rule);
* ``reaction``: the frame extrapolated with the tracked velocity and inflated by ``v_h T_r``
  (``services.safety.separation``, wave 2),

with the acceleration-aware barrier on or off (``braking``). Reported: the smallest distance
between the hand and the real robot surface (Franka's coarse capsules + hand; < 0 = contact),
the largest margin used and the steps that needed the fallback. The verdict lists the cases
where one rule lets the hand touch and the other does not.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

from hcbf.eval.output import Bundle, fmt, md_table
from hcbf.eval.progress import parallel_map

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "fast_hand.yaml"
START_X = 1.05


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    from hcbf.sim import run_simulation
    from services.scenario import load_scenario

    s = load_scenario(str(SCENARIO))
    s.perception = {**s.perception, "latency_s": float(task["latency"]), "margin": task["margin"]}
    s.safety = {**(s.safety or {}), "acceleration_aware": {0: bool(task["braking"])}}
    t_move = (START_X - float(task["stop_x"])) / float(task["speed"])
    y, z = 0.0, 0.5
    s.obstacles[0].motion = {"type": "waypoints", "points": [[0, START_X, y, z], [0.5, START_X, y, z],
                                                            [0.5 + t_move, float(task["stop_x"]), y, 0.45]]}
    res = run_simulation(s, task["method"])
    o = res.obstacles[0]
    return {k: task[k] for k in ("speed", "latency", "stop_x", "margin", "braking")} | {
        "d_ref": float(o["d_min_reference"]), "h_min": float(o["h_min"]), "margin_max": float(o["margin_max"]),
        "fallback_steps": int(res.status_counts.get("infeasible", 0) + res.status_counts.get("degraded", 0)),
        "steps": int(res.steps),
    }


def run(cfg: dict[str, Any], jobs: int | None = None) -> dict[str, Any]:
    c = cfg["fast_hand"]
    tasks = [{"speed": sp, "latency": la, "stop_x": x, "margin": m, "braking": b, "method": c["method"]}
             for sp, la, x, m, b in itertools.product(c["speeds"], c["latencies"], c["stop_x"], c["margins"],
                                                      c["braking"])]
    rows = parallel_map(run_one, tasks, jobs or cfg["jobs"], "fast hand runs")
    return {"rows": rows, "config": c, "verdicts": verdicts(rows)}


def verdicts(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Cases (speed, latency, stop, braking) where exactly one margin rule lets the hand touch."""
    key = lambda r: (r["speed"], r["latency"], r["stop_x"], r["braking"])  # noqa: E731
    by: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        by.setdefault(key(r), {})[r["margin"]] = r
    out: dict[str, list[dict[str, Any]]] = {"legacy_touches_reaction_not": [], "reaction_touches_legacy_not": [],
                                            "both_touch": [], "neither_touches": []}
    for k, pair in sorted(by.items()):
        if {"legacy", "reaction"} - set(pair):
            continue
        lt, rt = pair["legacy"]["d_ref"] < 0, pair["reaction"]["d_ref"] < 0
        case = {"speed": k[0], "latency": k[1], "stop_x": k[2], "braking": k[3],
                "d_ref_legacy": pair["legacy"]["d_ref"], "d_ref_reaction": pair["reaction"]["d_ref"]}
        name = ("both_touch" if lt and rt else "legacy_touches_reaction_not" if lt else
                "reaction_touches_legacy_not" if rt else "neither_touches")
        out[name].append(case)
    return out


def markdown(result: dict[str, Any]) -> str:
    c = result["config"]
    parts = ["## A fast hand: old margin rule vs reaction-time margin\n\n",
             f"`hcbf/scenarios/fast_hand.yaml` (arm holding, hand priority 0), method `{c['method']}`, 30 Hz camera. "
             "Cells: smallest distance to the real robot surface (m; < 0 = contact), largest margin used (m), "
             "fallback steps (degraded + infeasible).\n\n"]
    header = ["speed (m/s)", "latency (s)", "hand stops at x (m)", "accel.-aware barrier", "legacy", "reaction"]
    by: dict[tuple, dict[str, dict]] = {}
    for r in result["rows"]:
        by.setdefault((r["speed"], r["latency"], r["stop_x"], r["braking"]), {})[r["margin"]] = r
    table = []
    for k in sorted(by):
        cell = lambda r: "" if r is None else f"{r['d_ref']:+.3f}; margin {r['margin_max']:.2f}; fb {r['fallback_steps']}"  # noqa: E731
        table.append([fmt(k[0], 1), fmt(k[1], 2), fmt(k[2], 2), "on" if k[3] else "off",
                      cell(by[k].get("legacy")), cell(by[k].get("reaction"))])
    parts.append(md_table(header, table))
    v = result["verdicts"]
    parts.append(f"\nCases where the old rule lets the hand touch and the reaction margin does not: "
                 f"{len(v['legacy_touches_reaction_not'])}; the reverse: {len(v['reaction_touches_legacy_not'])}; "
                 f"both touch: {len(v['both_touch'])}; neither: {len(v['neither_touches'])} "
                 f"(of {sum(len(x) for x in v.values())}).\n")
    return "".join(parts)


def bundle(result: dict[str, Any], name: str = "fast_hand") -> Bundle:
    b = Bundle()
    b.json[f"{name}.json"] = result
    b.text[f"{name}.md"] = markdown(result)
    return b
