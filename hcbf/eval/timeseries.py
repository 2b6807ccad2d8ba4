"""Figs. 7-9: one run with the simulated person's head and hand near the end effector.

Two runs of the same task (``timeseries`` config: the Table 1 set-up, one seed): with the person
and with nobody there. Fig. 7: distances of head and hand from the end effector (and the hand's
relaxation). Fig. 8: joint velocities - performance command (Eq. 5), safe command with the
person, and the command of the no-obstacle run. Fig. 9: joint positions with and without the
person. The summary lists which joints deviate most (the paper: joints 1, 3 and 5).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hcbf.eval.output import Bundle, csv_text, figure_png, fmt, md_table
from shared.wire import Status


def _run(task: dict[str, Any]) -> dict[str, Any]:
    from hcbf.eval.common import fr3_ee_model
    from hcbf.eval.table1 import person_scenario
    from hcbf.sim import run_simulation

    cfg, with_person = task["cfg"], task["with_person"]
    ts, t1 = cfg["timeseries"], cfg["table1"]
    scenario = person_scenario(t1, cfg["human"], ts["trajectory"], int(ts["seed"]), 0,
                               duration=float(ts["duration"]), with_person=with_person)
    scenario.dt = float(ts["dt"])
    model = fr3_ee_model(float(t1["ee_radius"]))
    rec: dict[str, list] = {k: [] for k in ("t", "q", "qdot_perf", "qdot_safe", "ee", "p_des", "obs", "delta", "status")}

    def on_step(r) -> None:
        rec["t"].append(r.t)
        rec["q"].append(r.q)
        rec["qdot_perf"].append(r.qdot_perf)
        rec["qdot_safe"].append(r.qdot_safe)
        rec["ee"].append(r.ee)
        rec["p_des"].append(r.p_des)
        rec["obs"].append(r.obstacles.positions.copy())
        rec["delta"].append(float(r.result.deltas.get(1, 0.0)))
        rec["status"].append(r.result.status)

    res = run_simulation(scenario, "hcbf", seed=int(ts["seed"]), on_step=on_step, model=model)
    out = {k: np.asarray(v) for k, v in rec.items() if k not in ("status", "obs")}
    out["status"] = rec["status"]
    out["rmse"] = res.rmse
    if with_person:
        obs = np.asarray(rec["obs"])
        out["d_head"] = np.linalg.norm(out["ee"] - obs[:, 0], axis=1)
        out["d_hand"] = np.linalg.norm(out["ee"] - obs[:, 1], axis=1)
        out["obstacles"] = res.obstacles
    return out


def run(cfg: dict[str, Any]) -> dict[str, Any]:
    from hcbf.eval.progress import parallel_map

    person, free = parallel_map(_run, [{"cfg": cfg, "with_person": True}, {"cfg": cfg, "with_person": False}],
                                cfg["jobs"], "timeseries runs")
    dev = np.abs(person["q"] - free["q"])
    t = person["t"]
    rest = _rest_mask(person)
    active = np.array([s != Status.OK for s in person["status"]]) | (np.linalg.norm(
        person["qdot_safe"] - person["qdot_perf"], axis=1) > 1e-6)
    ts = cfg["timeseries"]
    t1 = cfg["table1"]
    summary = {
        "duration": float(ts["duration"]),
        "seed": int(ts["seed"]),
        "rmse_with_person": float(person["rmse"]),
        "rmse_without_person": float(free["rmse"]),
        "max_joint_deviation": dev.max(axis=0).tolist(),
        "rms_joint_deviation": np.sqrt((dev ** 2).mean(axis=0)).tolist(),
        "joints_by_deviation": (np.argsort(-dev.max(axis=0)) + 1).tolist(),
        "joints_by_deviation_at_rest": ((np.argsort(-dev[rest].max(axis=0)) + 1).tolist() if rest.any() else []),
        "rest_fraction": float(rest.mean()),
        "filter_active_fraction": float(active.mean()),
        "d_head_min": float(person["d_head"].min()),
        "d_hand_min": float(person["d_hand"].min()),
        "head_contact_distance": float(t1["head_radius"]) + float(t1["ee_radius"]),
        "hand_contact_distance": float(t1["hand_radius"]) + float(t1["ee_radius"]),
        "delta_max": float(person["delta"].max()),
        "violated": {o["name"]: bool(o["violated"]) for o in person["obstacles"]},
        "t_end": float(t[-1]),
    }
    return {"summary": summary, "config": {"timeseries": ts, "table1": t1, "human": cfg["human"]},
            "_person": person, "_free": free}


def _rest_mask(run: dict[str, Any]) -> np.ndarray:
    """Steps where the task reference is at rest (the paper's "desired position at rest")."""
    p = run["p_des"]
    v = np.vstack([np.zeros((1, 3)), np.diff(p, axis=0)]) / np.maximum(np.diff(run["t"], prepend=0.0), 1e-9)[:, None]
    return np.linalg.norm(v, axis=1) < 1e-6


def markdown(result: dict[str, Any]) -> str:
    s = result["summary"]
    out = [f"## Figs. 7-9 (ours): one {s['duration']:.0f} s run (seed {s['seed']}) with and without the person\n\n"]
    header = ["joint", *[str(i) for i in range(1, 8)]]
    rows = [["max abs(q_person - q_free) (rad)", *[fmt(v) for v in s["max_joint_deviation"]]],
            ["rms deviation (rad)", *[fmt(v) for v in s["rms_joint_deviation"]]]]
    out.append(md_table(header, rows))
    out.append(f"\n- joints by largest deviation: {s['joints_by_deviation']}; while the task reference is at rest "
               f"({100 * s['rest_fraction']:.0f} % of the run): {s['joints_by_deviation_at_rest']} "
               "(the paper: joints 1, 3 and 5 after t = 42 s).\n")
    out.append(f"- filter active (safe != performance) {100 * s['filter_active_fraction']:.1f} % of the steps; "
               f"hand δmax {s['delta_max']:.3f}.\n")
    out.append(f"- closest head {s['d_head_min']:.3f} m (contact at {s['head_contact_distance']:.2f} m), closest hand "
               f"{s['d_hand_min']:.3f} m (contact at {s['hand_contact_distance']:.2f} m); violated: {s['violated']}.\n")
    out.append(f"- tracking RMSE {s['rmse_with_person']:.4f} m with the person, {s['rmse_without_person']:.4f} m without.\n")
    return "".join(out)


def fig_distances(result: dict[str, Any]):
    import matplotlib.pyplot as plt

    p, s = result["_person"], result["summary"]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(p["t"], p["d_head"], color="tab:red", label="head (strict)")
    ax.plot(p["t"], p["d_hand"], color="tab:orange", label="hand (relaxed)")
    ax.axhline(s["head_contact_distance"], color="tab:red", ls=":", lw=1, label="head contact distance")
    ax.axhline(s["hand_contact_distance"], color="tab:orange", ls=":", lw=1, label="hand contact distance")
    ax.set_ylabel("distance from end effector (m)")
    ax.set_title("Fig. 7: head and hand distances from the end effector (simulated person)")
    ax.legend(fontsize=8, ncol=2)
    ax2.plot(p["t"], p["delta"], color="tab:blue")
    ax2.set_ylabel("hand δ (m/s)")
    ax2.set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def _joint_grid(title: str):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 2, figsize=(12, 9), sharex=True)
    return fig, axes.ravel()


def fig_velocities(result: dict[str, Any]):
    p, f = result["_person"], result["_free"]
    fig, axes = _joint_grid("velocities")
    for j in range(7):
        ax = axes[j]
        ax.plot(p["t"], p["qdot_perf"][:, j], color="tab:blue", lw=0.9, label="performance (Eq. 5)")
        ax.plot(f["t"], f["qdot_safe"][:, j], color="tab:red", lw=0.9, label="no obstacle")
        ax.plot(p["t"], p["qdot_safe"][:, j], color="k", lw=0.9, label="safe control (person)")
        ax.set_ylabel(f"joint {j + 1} (rad/s)")
    axes[6].set_xlabel("time (s)")
    axes[5].set_xlabel("time (s)")
    axes[5].tick_params(labelbottom=True)
    axes[7].axis("off")
    handles, labels = axes[0].get_legend_handles_labels()
    axes[7].legend(handles, labels, loc="center")
    fig.suptitle("Fig. 8: joint velocities with the relaxed hand constraint")
    fig.tight_layout()
    return fig


def fig_positions(result: dict[str, Any]):
    p, f = result["_person"], result["_free"]
    fig, axes = _joint_grid("positions")
    for j in range(7):
        ax = axes[j]
        ax.plot(f["t"], f["q"][:, j], color="tab:red", lw=1.0, label="no obstacle")
        ax.plot(p["t"], p["q"][:, j], "k-.", lw=1.0, label="head and hand near the end effector")
        ax.set_ylabel(f"joint {j + 1} (rad)")
    axes[6].set_xlabel("time (s)")
    axes[5].set_xlabel("time (s)")
    axes[5].tick_params(labelbottom=True)
    axes[7].axis("off")
    handles, labels = axes[0].get_legend_handles_labels()
    axes[7].legend(handles, labels, loc="center")
    fig.suptitle("Fig. 9: joint positions with the relaxed hand constraint")
    fig.tight_layout()
    return fig


def bundle(result: dict[str, Any]) -> Bundle:
    p, f = result["_person"], result["_free"]
    rows = []
    for k in range(len(p["t"])):
        row = {"t": float(p["t"][k]), "d_head": float(p["d_head"][k]), "d_hand": float(p["d_hand"][k]),
               "delta_hand": float(p["delta"][k]), "status": p["status"][k]}
        for j in range(7):
            row[f"q{j + 1}"] = float(p["q"][k, j])
            row[f"q{j + 1}_free"] = float(f["q"][k, j])
            row[f"qdot_perf{j + 1}"] = float(p["qdot_perf"][k, j])
            row[f"qdot_safe{j + 1}"] = float(p["qdot_safe"][k, j])
            row[f"qdot_free{j + 1}"] = float(f["qdot_safe"][k, j])
        rows.append(row)
    data = {k: v for k, v in result.items() if not k.startswith("_")}
    b = Bundle()
    b.json["timeseries.json"] = data
    b.text["timeseries.csv"] = csv_text(rows)
    b.text["timeseries.md"] = markdown(result)
    b.png["timeseries_distances.png"] = figure_png(fig_distances(result))
    b.png["timeseries_velocities.png"] = figure_png(fig_velocities(result))
    b.png["timeseries_positions.png"] = figure_png(fig_positions(result))
    return b
