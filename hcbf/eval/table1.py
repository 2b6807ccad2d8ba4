"""Table 1: the four task trajectories with a (simulated) person's head and hand near the tool.

Set-up (paper, Section 4): barriers between the end effector and the head (strict, priority 0)
and the hand (relaxed, priority 1); the performance controller of Eq. 5 on each of the four
tasks (pick & place, circular X-Y, circular Y-Z, square), 10 runs each. Per run and body part
we report the mean centre distance ``d_rel`` and the mean ``v_rel`` (Eq. 16) over the instances
with ``d < 0.6 m`` or ``v_rel < 0``, and the largest relaxation ``delta_max`` of the hand rows.

The person is ``hcbf.eval.human.SimulatedPerson`` (the paper's was real). The same runs feed
Fig. 10 (``hcbf.eval.fig10``): 4 trajectories x 10 runs = the paper's 40 runs.
"""

from __future__ import annotations

import json
import statistics
from typing import Any

import numpy as np

from hcbf.eval import metrics, reference
from hcbf.eval.output import Bundle, csv_text, figure_png, fmt, md_table
from hcbf.eval.progress import parallel_map

PARTS = ("head", "hand")


def person_scenario(t1: dict[str, Any], human: dict[str, Any], trajectory: dict[str, Any], seed: int,
                    traj_index: int, duration: float | None = None, with_person: bool = True):
    """A ``Scenario`` with the Table 1 filter, ``trajectory``, and the simulated person."""
    from hcbf.eval.common import seed_sequence, with_motions
    from hcbf.eval.human import person_motions
    from services.scenario import parse_scenario

    obstacles = []
    if with_person:
        obstacles = [  # placeholder motions: replaced by the person model below
            {"name": "head", "priority": 0, "radius": float(t1["head_radius"]),
             "motion": {"type": "static", "start": [1.0, 0.0, 0.75]}},
            {"name": "hand", "priority": 1, "radius": float(t1["hand_radius"]),
             "motion": {"type": "static", "start": [0.9, -0.25, 0.1]}},
        ]
    raw = {
        "name": f"table1-{trajectory.get('type', 'task')}",
        "seed": int(seed),
        "duration": float(duration if duration is not None else t1["duration"]),
        "dt": float(t1["dt"]),
        "trajectory": dict(trajectory),
        "obstacles": obstacles,
        "safety": dict(t1["safety"]),
    }
    scenario = parse_scenario(raw, raw["name"])
    if with_person:
        ee = float(t1["ee_radius"])
        hand_contact = float(t1["hand_radius"]) + ee
        head_contact = float(t1["head_radius"]) + ee
        ss = seed_sequence(seed, traj_index)
        with_motions(scenario, lambda: person_motions(ss, human, hand_contact, head_contact))
    return scenario


class _Recorder:
    """``on_step`` callback: end-effector and body-part states per step."""

    def __init__(self, ee0: np.ndarray, dt: float) -> None:
        self.prev_ee = np.asarray(ee0, dtype=float)
        self.dt = dt
        self.t: list[float] = []
        self.ee: list[np.ndarray] = []
        self.v_ee: list[np.ndarray] = []
        self.pos: list[np.ndarray] = []
        self.vel: list[np.ndarray] = []
        self.delta: list[float] = []
        self.status: list[str] = []

    def __call__(self, rec) -> None:
        self.t.append(rec.t)
        self.v_ee.append((rec.ee - self.prev_ee) / self.dt)  # the step's mean velocity, like the person's
        self.prev_ee = rec.ee.copy()
        self.ee.append(rec.ee.copy())
        self.pos.append(rec.obstacles.positions.copy())
        self.vel.append(rec.obstacles.velocities.copy())
        self.delta.append(float(rec.result.deltas.get(1, 0.0)))
        self.status.append(rec.result.status)


def run_person(task: dict[str, Any]) -> dict[str, Any]:
    """One Table 1 run (worker function): summary numbers and the per-step (d, v_rel) series."""
    from hcbf.eval.common import fr3_ee_model
    from hcbf.sim import run_simulation

    t1, human = task["cfg"], task["human"]
    scenario = person_scenario(t1, human, task["trajectory"], task["seed"], task["traj_index"])
    model = fr3_ee_model(float(t1["ee_radius"]))
    rec = _Recorder(model.compute(scenario.q0).ee_position, scenario.dt)
    res = run_simulation(scenario, task.get("method", "hcbf"), seed=task["seed"], on_step=rec, model=model)
    ee = np.array(rec.ee)
    v_ee = np.array(rec.v_ee)
    pos = np.array(rec.pos)  # (T, 2, 3): head, hand
    vel = np.array(rec.vel)
    out: dict[str, Any] = {
        "trajectory": task["name"],
        "method": task.get("method", "hcbf"),
        "run": task["run"],
        "seed": task["seed"],
        "delta_max": float(res.delta_max.get("1", 0.0)),
        "rmse": float(res.rmse),
        "status_counts": dict(res.status_counts),
        "series": {},
    }
    d_roi = float(t1["roi_distance"])
    for k, part in enumerate(PARTS):
        d = np.linalg.norm(ee - pos[:, k], axis=1)
        v = metrics.relative_velocity(ee, v_ee, pos[:, k], vel[:, k])
        mean_d, mean_v, n = metrics.table1_means(d, v, d_roi)
        obst = res.obstacles[k]
        out[f"{part}_d_rel"] = mean_d
        out[f"{part}_v_rel"] = mean_v
        out[f"{part}_instances"] = n
        out[f"{part}_d_centre_min"] = float(d.min())
        out[f"{part}_surface_min"] = float(obst["d_min"])
        out[f"{part}_violated"] = bool(obst["violated"])
        out[f"{part}_speed_max"] = float(np.linalg.norm(vel[:, k], axis=1).max())
        out["series"][f"{part}_d"] = d.astype(np.float32)
        out["series"][f"{part}_v"] = np.asarray(v, dtype=np.float32)
    return out


def person_tasks(cfg: dict[str, Any], runs: int) -> list[dict[str, Any]]:
    t1 = cfg["table1"]
    first = int(t1["first_seed"])
    return [
        {"name": name, "trajectory": traj, "traj_index": i, "run": r + 1, "seed": first + r, "cfg": t1,
         "human": cfg["human"]}
        for i, (name, traj) in enumerate(t1["trajectories"].items())
        for r in range(runs)
    ]


def person_runs(cfg: dict[str, Any], runs: int, cache: dict[str, Any] | None = None, label: str = "person runs"):
    """The runs of Table 1 / Fig. 10 (computed once per configuration when ``cache`` is shared)."""
    key = json.dumps({"t1": cfg["table1"], "human": cfg["human"], "runs": runs}, sort_keys=True, default=str)
    if cache is not None and cache.get("person_key") == key:
        return cache["person_runs"]
    results = parallel_map(run_person, person_tasks(cfg, runs), cfg["jobs"], label)
    if cache is not None:
        cache["person_key"], cache["person_runs"] = key, results
    return results


def _stats(values: list[float]) -> dict[str, float]:
    vals = [v for v in values if v is not None and np.isfinite(v)]
    if not vals:
        return {"mean": float("nan"), "sd": float("nan"), "n": 0}
    return {"mean": statistics.fmean(vals), "sd": statistics.stdev(vals) if len(vals) > 1 else 0.0, "n": len(vals)}


FIELDS = ("head_d_rel", "head_v_rel", "hand_d_rel", "hand_v_rel", "delta_max")


def run(cfg: dict[str, Any], cache: dict[str, Any] | None = None) -> dict[str, Any]:
    runs_n = int(cfg["table1"]["runs"])
    runs = person_runs(cfg, runs_n, cache, "table1 runs")
    rows = [{k: v for k, v in r.items() if k != "series"} for r in runs]
    names = list(cfg["table1"]["trajectories"])
    summary: dict[str, Any] = {}
    for name in names:
        rs = [r for r in rows if r["trajectory"] == name]
        summary[name] = {f: _stats([r[f] for r in rs]) for f in FIELDS}
        summary[name]["head_farther_runs"] = sum(
            1 for r in rs if np.isfinite(r["head_d_rel"]) and np.isfinite(r["hand_d_rel"]) and r["head_d_rel"] > r["hand_d_rel"])
        summary[name]["head_violations"] = sum(r["head_violated"] for r in rs)
        summary[name]["hand_violations"] = sum(r["hand_violated"] for r in rs)
        summary[name]["head_surface_min"] = min(r["head_surface_min"] for r in rs)
        summary[name]["hand_surface_min"] = min(r["hand_surface_min"] for r in rs)
        summary[name]["runs"] = len(rs)
    paper_rows = reference.TABLE1
    paper_farther = {n: sum(1 for r in paper_rows[n] if r[0] > r[2]) for n in paper_rows}
    n_all = len(rows)
    claims = {
        "head_farther_than_hand": {
            "ours": sum(summary[n]["head_farther_runs"] for n in names),
            "of": n_all,
            "paper": sum(paper_farther.values()),
            "paper_of": sum(len(v) for v in paper_rows.values()),
        },
        "head_never_violated": {"holds": all(summary[n]["head_violations"] == 0 for n in names),
                                "violations": sum(summary[n]["head_violations"] for n in names)},
        "max_speed_head": max(r["head_speed_max"] for r in rows),
        "max_speed_hand": max(r["hand_speed_max"] for r in rows),
    }
    # The same runs with the other methods (issue 12): head / hand per method, pooled.
    by_method = {"hcbf": method_summary(rows)}
    for m in [m for m in cfg["table1"].get("methods", ["hcbf"]) if m != "hcbf"]:
        tasks = [t | {"method": m} for t in person_tasks(cfg, runs_n)]
        other = parallel_map(run_person, tasks, cfg["jobs"], f"table1 {m} runs")
        by_method[m] = method_summary([{k: v for k, v in r.items() if k != "series"} for r in other])
    return {"rows": rows, "summary": summary, "claims": claims, "paper": reference.table1_summary(),
            "by_method": by_method,
            "config": {"table1": cfg["table1"], "human": cfg["human"]}, "_runs": runs}


def method_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Pooled over trajectories and runs: head / hand d_rel, violations, closest approach, RMSE."""
    return {
        "runs": len(rows),
        **{f: _stats([r[f] for r in rows]) for f in ("head_d_rel", "hand_d_rel", "delta_max", "rmse")},
        "head_violations": sum(r["head_violated"] for r in rows),
        "hand_violations": sum(r["hand_violated"] for r in rows),
        "head_surface_min": min(r["head_surface_min"] for r in rows),
        "hand_surface_min": min(r["hand_surface_min"] for r in rows),
        "head_farther_runs": sum(1 for r in rows if np.isfinite(r["head_d_rel"]) and np.isfinite(r["hand_d_rel"])
                                 and r["head_d_rel"] > r["hand_d_rel"]),
    }


def methods_markdown(result: dict[str, Any]) -> str:
    """Table 1's runs with every method (same person, same seeds)."""
    bm = result.get("by_method") or {}
    header = ["method", "runs", "head d_rel mean", "hand d_rel mean", "head farther than hand", "head violated runs",
              "hand violated runs", "closest head surface (m)", "closest hand surface (m)", "hand δmax mean",
              "RMSE mean"]
    table = []
    for m in ("cbf", "hcbf", "lexicographic"):
        x = bm.get(m)
        if x:
            table.append([m, x["runs"], fmt(x["head_d_rel"]["mean"], 3), fmt(x["hand_d_rel"]["mean"], 3),
                          f"{x['head_farther_runs']}/{x['runs']}", x["head_violations"], x["hand_violations"],
                          fmt(x["head_surface_min"], 3), fmt(x["hand_surface_min"], 3),
                          fmt(x["delta_max"]["mean"], 3), fmt(x["rmse"]["mean"], 4)])
    return "\n### Table 1's runs with every method\n\n" + md_table(header, table)


# -- rendering ---------------------------------------------------------------------------------
def markdown(result: dict[str, Any]) -> str:
    rows = result["rows"]
    names = list(result["config"]["table1"]["trajectories"])
    title = reference.TRAJECTORY_TITLES
    n_runs = max((r["run"] for r in rows), default=0)
    parts = ["## Table 1 (ours), paper layout\n\n",
             "Per run: mean d_rel (m) and v_rel (m/s, Eq. 16) of the end effector to head and hand over the "
             f"instances with d < {result['config']['table1']['roi_distance']} m or v_rel < 0, and the hand's "
             "largest relaxation delta_max. Simulated person (hcbf/eval/human.py).\n\n"]
    header = ["run"]
    for n in names:
        t = title.get(n, n)
        header += [f"{t} head d_rel", "head v_rel", "hand d_rel", "hand v_rel", "δmax"]
    table = []
    idx = {(r["trajectory"], r["run"]): r for r in rows}
    for i in range(1, n_runs + 1):
        line: list[Any] = [i]
        for n in names:
            r = idx.get((n, i))
            line += [fmt(r[f]) for f in FIELDS] if r else [""] * 5
        table.append(line)
    for label, src in (("mean (ours)", result["summary"]), ("mean (paper)", result["paper"])):
        line = [f"**{label}**"]
        for n in names:
            s = src.get(n)
            line += [fmt(s[f]["mean"]) if s else "" for f in FIELDS]
        table.append(line)
    parts.append(md_table(header, table))
    parts.append("\n## Beside the paper: mean ± sd over runs\n\n")
    header = ["trajectory", "head d_rel ours", "paper", "head v_rel ours", "paper", "hand d_rel ours", "paper",
              "hand v_rel ours", "paper", "δmax ours", "paper"]
    table = []
    for n in names:
        s, p = result["summary"][n], result["paper"].get(n, {})
        line = [title.get(n, n)]
        for f in FIELDS:
            line.append(f"{fmt(s[f]['mean'])} ± {fmt(s[f]['sd'])}")
            line.append(f"{fmt(p[f]['mean'])} ± {fmt(p[f]['sd'])}" if f in p else "")
        table.append(line)
    parts.append(md_table(header, table))
    c = result["claims"]
    hf = c["head_farther_than_hand"]
    parts.append("\n## Checks\n\n")
    parts.append(f"- head d_rel > hand d_rel in {hf['ours']}/{hf['of']} of our runs "
                 f"(paper: {hf['paper']}/{hf['paper_of']}).\n")
    parts.append(f"- head barrier (strict) violated in {c['head_never_violated']['violations']} runs; "
                 f"hand barrier (relaxed) violated in {sum(result['summary'][n]['hand_violations'] for n in names)} "
                 f"of {len(rows)} runs.\n")
    parts.append(f"- largest simulated speeds: head {c['max_speed_head']:.2f} m/s (ISO 13855 body: 1.6), "
                 f"hand {c['max_speed_hand']:.2f} m/s (hand/arm: 2.0).\n")
    return "".join(parts)


def figure(result: dict[str, Any]):
    import matplotlib.pyplot as plt

    names = list(result["config"]["table1"]["trajectories"])
    title = reference.TRAJECTORY_TITLES
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    xs = np.arange(len(names))
    specs = [
        (axes[0], ("head_d_rel", "hand_d_rel"), "mean d_rel (m)", "Distance to the end effector"),
        (axes[1], ("head_v_rel", "hand_v_rel"), "mean v_rel (m/s)", "Relative velocity (Eq. 16)"),
        (axes[2], ("delta_max",), "δmax (m/s)", "Largest hand relaxation"),
    ]
    colors = {"head": "tab:red", "hand": "tab:orange", "delta": "tab:blue"}
    for ax, fields, ylabel, ttl in specs:
        k = len(fields) * 2
        w = 0.8 / k
        j = 0
        for f in fields:
            c = colors[f.split("_")[0]]
            for src, label, alpha, hatch in ((result["summary"], "ours", 0.95, None), (result["paper"], "paper", 0.45, "//")):
                means = [src[n][f]["mean"] if n in src else np.nan for n in names]
                sds = [src[n][f]["sd"] if n in src else 0 for n in names]
                ax.bar(xs + (j - (k - 1) / 2) * w, means, w, yerr=sds, capsize=2, color=c, alpha=alpha, hatch=hatch,
                       label=f"{f.replace('_', ' ')} ({label})")
                j += 1
        ax.set_xticks(xs, [title.get(n, n) for n in names], fontsize=8)
        ax.set_ylabel(ylabel)
        ax.set_title(ttl)
        ax.legend(fontsize=7, loc="upper right" if fields == ("delta_max",) else "lower right", framealpha=0.9)
        ax.axhline(0, color="k", lw=0.6)
    fig.suptitle("Table 1: head (strict) and hand (relaxed) near the end effector, ours vs paper (mean ± sd)")
    fig.tight_layout()
    return fig


def bundle(result: dict[str, Any]) -> Bundle:
    data = {k: v for k, v in result.items() if not k.startswith("_")}
    b = Bundle()
    b.json["table1.json"] = data
    b.text["table1.csv"] = csv_text([{k: v for k, v in r.items() if not isinstance(v, dict)} for r in result["rows"]])
    b.text["table1.md"] = markdown(result) + methods_markdown(result)
    b.png["table1.png"] = figure_png(figure(result))
    return b
