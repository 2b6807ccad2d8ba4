"""Fidelity follow-ups of Table 3 (issue 12): what the comparison depends on.

Each variant is the Table 3 experiment (``hcbf.eval.table3.run_one``: same scenarios, task,
seeds, audit) with one choice changed, run for every method:

* ``gamma_<g>``: the CBF gain of every level (the paper states 1.0 for all). The paired RMSE
  difference of each method to the plain CBF per gamma says whether "relaxation tracks better
  / worse" is a property of the method or of gamma.
* ``equal_radii``: red, blue and green all ``equal_radius`` (ours: 0.1 / 0.07 / 0.05 m), so any
  remaining blue/green difference in violations and relaxation comes from the weights (beta
  500 vs 250), not from the sphere sizes.
* ``accel_aware``: the acceleration-aware barrier on level 0 (red), against the velocity-level
  barrier of Table 3 (``gamma_1``): does braking early keep red more often?
* ``two_heads``: red and blue both priority 0 and green priority 1 with a cap on its relaxation,
  blue starting opposite red about the end effector (``mirror``) so the two strict spheres close
  in from both sides: the filter's secondary stage (the most imminent priority-0 sphere strict,
  the other relaxed) is reached, which Table 3 never does; ``stage_steps`` counts it. (With
  Table 2's random starts the two rarely conflict: the primary then fails only where one sphere
  alone is infeasible, and the secondary, keeping that one strict, fails too.)
* ``fr3_hand``: Table 3 on the services' set-up (capsule geometry, epsilon 0.02, the
  acceleration-aware barrier on level 0, a 30 Hz camera 50 ms late with noise): the methods
  compared where the barrier encloses the real robot. Table 2's spheres chase the flange, which
  lies inside the hand's capsules, so every method is pushed much harder here than on the
  paper's spheres (docs/geometry.md).
"""

from __future__ import annotations

import copy
from typing import Any

from hcbf.eval import table3
from hcbf.eval.output import Bundle, fmt, md_table
from hcbf.eval.progress import parallel_map


def variants(cfg: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Variant name -> the ``table3`` section it runs with."""
    f = cfg["fidelity"]
    base = copy.deepcopy(cfg["table3"])
    base["seeds"] = int(f["seeds"])
    base["methods"] = list(f["methods"])
    out: dict[str, dict[str, Any]] = {}
    for g in f["gammas"]:
        v = copy.deepcopy(base)
        v["safety"] = {**v["safety"], "gamma": float(g)}
        out[f"gamma_{g:g}"] = v
    v = copy.deepcopy(base)
    v["radii"] = {name: float(f["equal_radius"]) for name in table3.OBSTACLES}
    out["equal_radii"] = v
    v = copy.deepcopy(base)
    v["safety"] = {**v["safety"], "acceleration_aware": {0: True}}
    out["accel_aware"] = v
    v = copy.deepcopy(base)
    v["priorities"] = dict(f["two_heads"]["priorities"])
    v["safety"] = {**v["safety"], "delta_max": dict(f["two_heads"]["delta_max"])}
    v["mirror"] = dict(f["two_heads"].get("mirror") or {})
    out["two_heads"] = v
    if f.get("fr3_hand"):
        fh = f["fr3_hand"]
        v = copy.deepcopy(base)
        v["geometry"] = str(fh["geometry"])
        v["perception"] = dict(fh.get("perception") or {})
        v["safety"] = {**v["safety"], "epsilon": float(fh["epsilon"]),
                       "acceleration_aware": dict(fh.get("acceleration_aware") or {})}
        out["fr3_hand"] = v
    return out


def run(cfg: dict[str, Any], jobs: int | None = None) -> dict[str, Any]:
    vs = variants(cfg)
    tasks = [(name, t) for name, v in vs.items() for t in table3.tasks({"table3": v})]
    results = parallel_map(table3.run_one, [t for _, t in tasks], jobs or cfg["jobs"], "fidelity runs")
    out: dict[str, Any] = {}
    for name, v in vs.items():
        idx = [i for i, (n, _) in enumerate(tasks) if n == name]
        rows = [results[i]["row"] for i in idx]
        details = [{"scenario": tasks[i][1]["scenario"], "method": tasks[i][1]["method"], "seed": tasks[i][1]["seed"],
                    **results[i]["detail"]} for i in idx]
        out[name] = {"rows": rows, "summary": {"by_scenario": table3.summarize(rows, details, float(v["ci_level"])),
                                               "details": details, "config": v, "n_seeds": int(v["seeds"])},
                     "targets": table3.targets(rows, float(v["ci_level"]))}
    return {"variants": out, "config": cfg["fidelity"]}


def _viol(s: dict[str, Any]) -> str:
    return " / ".join(str(s["violation"][o]["count"]) for o in table3.OBSTACLES)


def markdown(result: dict[str, Any]) -> str:
    f = result["config"]
    vs = result["variants"]
    n = f["seeds"]
    parts = [f"## Fidelity follow-ups ({n} seeds per scenario and method, all three scenarios pooled)\n\n"]
    # gamma sweep
    parts.append("### Baseline gamma sweep: RMSE and paired differences to the plain CBF\n\n"
                 "gamma is the CBF gain of every level (the paper: 1.0). Paired: the same scenario and seed. "
                 "Violated runs red / blue / green.\n\n")
    header = ["gamma", "method", "RMSE mean", "RMSE - cbf (mean, 95 % CI)", "runs with larger RMSE than cbf",
              "violated runs R / B / G", "red violated while LP-feasible (steps)"]
    table = []
    for g in f["gammas"]:
        v = vs[f"gamma_{g:g}"]
        for m in f["methods"]:
            s = v["summary"]["by_scenario"]["all"].get(m)
            t = v["targets"].get(m)
            if not s or not t:
                continue
            d = t["rmse_minus_cbf"]
            table.append([f"{g:g}", m, fmt(s["rmse"]["mean"], 4),
                          "" if m == "cbf" else f"{d['mean']:+.4f} [{d['ci'][0]:+.4f}, {d['ci'][1]:+.4f}]",
                          "" if m == "cbf" else f"{d['a_larger']} of {d['n']}", _viol(s),
                          s["red_violated_feasible_steps"]])
    parts.append(md_table(header, table))
    # equal radii
    parts.append("\n### Equal radii: is the blue/green ordering the radii or beta?\n\n")
    header = ["variant", "method", "violated runs R / B / G", "δmax blue mean", "δmax green mean",
              "d_min blue mean", "d_min green mean"]
    table = []
    for name, label in (("gamma_1", "Table 3 radii (0.10 / 0.07 / 0.05 m)"),
                        ("equal_radii", f"all {f['equal_radius']:g} m")):
        v = vs.get(name)
        if v is None:
            continue
        for m in f["methods"]:
            s = v["summary"]["by_scenario"]["all"].get(m)
            if s:
                table.append([label, m, _viol(s), fmt(s["delta_max"]["blue"]["mean"], 4),
                              fmt(s["delta_max"]["green"]["mean"], 4), fmt(s["d_min"]["blue"]["mean"], 3),
                              fmt(s["d_min"]["green"]["mean"], 3)])
    parts.append(md_table(header, table))
    # acceleration-aware barrier
    parts.append("\n### The acceleration-aware barrier on red (level 0) vs the velocity-level barrier\n\n")
    header = ["barrier", "method", "violated runs R / B / G", "deepest red (m)", "infeasible steps",
              "red violated while LP-feasible (steps)", "RMSE mean"]
    table = []
    for name, label in (("gamma_1", "velocity level (Table 3)"), ("accel_aware", "acceleration-aware on red")):
        v = vs.get(name)
        if v is None:
            continue
        for m in f["methods"]:
            s = v["summary"]["by_scenario"]["all"].get(m)
            if s:
                deep = max((max(0.0, -r["d_min"]["red"]) for r in v["rows"] if r["method"] == m), default=0.0)
                table.append([label, m, _viol(s), f"{deep:.3f}", f"{100 * s['step_status_fraction']['infeasible']:.2f} %",
                              s["red_violated_feasible_steps"], fmt(s["rmse"]["mean"], 4)])
    parts.append(md_table(header, table))
    # two heads
    th = f["two_heads"]
    parts.append(f"\n### Two priority-0 spheres and a cap: the secondary stage\n\n"
                 f"Priorities {th['priorities']}, cap delta_max {th['delta_max']} on level 1, start of "
                 f"{', '.join(f'{a} opposite {b}' for a, b in (th.get('mirror') or {}).items()) or 'Table 2'} "
                 "(about the end effector). Steps per filter stage over all runs; red and blue are both strict "
                 "(level 0).\n\n")
    header = ["method", "violated runs R / B / G", "RMSE mean", "stage steps", "degraded steps", "infeasible steps"]
    table = []
    v = vs["two_heads"]
    for m in f["methods"]:
        s = v["summary"]["by_scenario"]["all"].get(m)
        if s:
            stages = ", ".join(f"{k} {c}" for k, c in s["stage_steps"].items())
            table.append([m, _viol(s), fmt(s["rmse"]["mean"], 4), stages,
                          f"{100 * s['step_status_fraction']['degraded']:.2f} %",
                          f"{100 * s['step_status_fraction']['infeasible']:.2f} %"])
    parts.append(md_table(header, table))
    if "fr3_hand" in vs:
        fh = f["fr3_hand"]
        v = vs["fr3_hand"]
        parts.append(f"\n### Table 3 on the services' set-up (geometry {fh['geometry']}, epsilon {fh['epsilon']}, "
                     f"acceleration-aware on {sorted(int(k) for k, x in (fh.get('acceleration_aware') or {}).items() if x)}"
                     f", perception {fh.get('perception') or 'ideal'})\n\n"
                     "Barrier values on the filter's capsules (h < -1 mm counts as violated); the issue-12 targets "
                     "against the plain CBF on the same seeds.\n\n")
        header = ["method", "violated runs R / B / G", "red violated while LP-feasible (steps)",
                  "red kept where cbf violated it", "blue / green viol. where cbf kept red (method / cbf)",
                  "RMSE mean", "infeasible steps"]
        tg = v["targets"]
        table = []
        for m in f["methods"]:
            s = v["summary"]["by_scenario"]["all"].get(m)
            t = tg.get(m)
            if s and t:
                lw = t["lower_where_cbf_kept_red"]
                table.append([m, _viol(s), t["red_violated_feasible_steps"],
                              f"{t['red_kept_where_cbf_violated']} of {t['cbf_red_violated_runs']}",
                              f"{lw['blue']['method_runs']} / {lw['blue']['cbf_runs']}, "
                              f"{lw['green']['method_runs']} / {lw['green']['cbf_runs']} (of {t['cbf_kept_red_runs']})",
                              fmt(s["rmse"]["mean"], 4), f"{100 * s['step_status_fraction']['infeasible']:.2f} %"])
        parts.append(md_table(header, table))
    return "".join(parts)


def bundle(result: dict[str, Any], name: str = "fidelity") -> Bundle:
    b = Bundle()
    b.json[f"{name}.json"] = result
    b.text[f"{name}.md"] = markdown(result)
    return b
