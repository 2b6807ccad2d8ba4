"""Fig. 11: a 2-DOF planar arm and two prioritised obstacles (red over green).

The arm is a two-link planar URDF (z-axis revolute joints) loaded by the project's
``RobotModel``; the run is the project's closed loop (``hcbf.sim.run_simulation``: performance
controller of Eq. 5, ``SafetyStep`` / ``HierarchicalCBFFilter``, kinematic arm) - only the robot
model differs from the FR3 runs. The end effector holds a goal while the two spheres chase it
with the spring-damper of Eq. 17. Five panels, as in the paper:

1. the initial set-up;
2. no relaxation (``cbf``: both barriers strict) - the end effector retreats between them;
3. green relaxed (``hcbf``, green at priority 1 with weight ``beta``) - it keeps away from red
   and lets green come closer;
4. green's relaxation capped at 0.6 (``delta_max``) with a cheaper ``beta`` - the cap bounds how
   close green can get;
5. a high cap with the same cheap ``beta`` - green collides with the end effector.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hcbf.eval.output import Bundle, csv_text, figure_png, fmt, md_table

PANELS = ("no_relaxation", "relaxed", "capped", "high_cap")
TITLES = {
    "setup": "(1) initial set-up",
    "no_relaxation": "(2) no relaxation",
    "relaxed": "(3) green relaxed",
    "capped": "(4) relaxation capped",
    "high_cap": "(5) high cap",
}


def planar_urdf(l1: float, l2: float, v_max: float) -> str:
    joint = ('<joint name="{n}" type="revolute"><parent link="{p}"/><child link="{c}"/>'
             '<origin xyz="{x} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>'
             '<limit lower="-3.1" upper="3.1" velocity="{v}" effort="10"/></joint>')
    inertial = ('<inertial><mass value="1.0"/><origin xyz="0 0 0"/>'
                '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>')
    return "\n".join([
        '<?xml version="1.0"?>',
        '<robot name="planar2">',
        f'<link name="base">{inertial}</link>',
        f'<link name="link1">{inertial}</link>',
        f'<link name="link2">{inertial}</link>',
        '<link name="ee"/>',
        joint.format(n="joint1", p="base", c="link1", x=0.0, v=v_max),
        joint.format(n="joint2", p="link1", c="link2", x=l1, v=v_max),
        f'<joint name="ee_joint" type="fixed"><parent link="link2"/><child link="ee"/>'
        f'<origin xyz="{l2} 0 0" rpy="0 0 0"/></joint>',
        "</robot>",
    ])


def planar_model(cfg: dict[str, Any]):
    """The 2-DOF arm as a ``RobotModel`` with one sphere at the end effector."""
    from shared.robot.model import RobotModel, SphereSpec

    l1, l2 = (float(v) for v in cfg["link_lengths"])
    with tempfile.TemporaryDirectory(prefix="hcbf-fig11-") as tmp:
        path = Path(tmp) / "planar2.urdf"
        path.write_text(planar_urdf(l1, l2, float(cfg["v_max"])))
        return RobotModel(urdf_path=path, spheres=[SphereSpec("ee", "ee", (0.0, 0.0, 0.0), float(cfg["ee_radius"]))],
                          ee_frame="ee")


def planar_ik(p: np.ndarray, lengths, elbow: float = 1.0) -> np.ndarray:
    """Joint angles putting the end effector at ``p`` (x, y); ``elbow`` = +1 or -1 branch."""
    l1, l2 = lengths
    x, y = float(p[0]), float(p[1])
    c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    if abs(c2) > 1:
        raise ValueError(f"fig11.ee_start {p} is out of reach")
    q2 = elbow * np.arccos(c2)
    q1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    return np.array([q1, q2])


def panel_scenario(cfg: dict[str, Any], panel: str):
    from services.scenario import parse_scenario

    obstacles = []
    for name, o in cfg["obstacles"].items():
        obstacles.append({
            "name": name, "priority": int(o["priority"]), "radius": float(o["radius"]),
            "motion": ({"type": "linear", "start": [float(v) for v in o["start"]],
                        "velocity": [float(v) for v in o["velocity"]]} if o.get("velocity") is not None else
                       {"type": "spring_damper", "start": [float(v) for v in o["start"]], **cfg["spring"]}),
        })
    safety: dict[str, Any] = {"gamma": float(cfg["gamma"]), "performance_weight": float(cfg["performance_weight"]),
                              "epsilon": float(cfg.get("epsilon", 0.0)), "acceleration_aware": {}}
    if panel in cfg["panels"]:
        p = cfg["panels"][panel]
        safety["beta"] = {1: float(p["beta"])}
        if p.get("delta_max") is not None:
            safety["delta_max"] = {1: float(p["delta_max"])}
    raw = {
        "name": f"fig11-{panel}",
        "duration": float(cfg["duration"]),
        "dt": float(cfg["dt"]),
        "trajectory": {"type": "hold", "position": [float(v) for v in cfg["ee_start"]]},
        "obstacles": obstacles,
        "safety": safety,
    }
    scenario = parse_scenario(raw, raw["name"])
    scenario.q0 = q0_of(cfg)  # parse_scenario assumes 7 joints (FR3); the planar arm has 2
    return scenario


def q0_of(cfg: dict[str, Any]) -> np.ndarray:
    return planar_ik(np.asarray(cfg["ee_start"], dtype=float), [float(v) for v in cfg["link_lengths"]], 1.0)


def arm_points(q: np.ndarray, lengths) -> np.ndarray:
    """Base, elbow and end-effector positions (3, 2) of the planar arm, for drawing."""
    l1, l2 = lengths
    elbow = np.array([l1 * np.cos(q[0]), l1 * np.sin(q[0])])
    ee = elbow + np.array([l2 * np.cos(q[0] + q[1]), l2 * np.sin(q[0] + q[1])])
    return np.array([[0.0, 0.0], elbow, ee])


def run_panel(task: dict[str, Any]) -> dict[str, Any]:
    from hcbf.sim import run_simulation

    cfg, panel = task["cfg"], task["panel"]
    model = planar_model(cfg)
    scenario = panel_scenario(cfg, panel)
    method = "cbf" if panel == "no_relaxation" else "hcbf"
    trace: dict[str, list] = {"ee": [], "q": [], "obs": [], "delta": [], "status": []}

    def on_step(rec) -> None:
        trace["ee"].append(rec.ee[:2].copy())
        trace["q"].append(rec.q.copy())
        trace["obs"].append(rec.obstacles.positions[:, :2].copy())
        trace["delta"].append(float(rec.result.deltas.get(1, 0.0)))
        trace["status"].append(rec.result.status)

    res = run_simulation(scenario, method, on_step=on_step, model=model)
    ee = np.array(trace["ee"])
    obs = np.array(trace["obs"])
    ee_r = float(cfg["ee_radius"])
    names = list(cfg["obstacles"])
    radii = np.array([float(cfg["obstacles"][n]["radius"]) for n in names])
    surf = np.linalg.norm(ee[:, None, :] - obs, axis=2) - ee_r - radii[None, :]
    statuses = {s: trace["status"].count(s) for s in sorted(set(trace["status"]))}
    k_close = int(np.argmin(surf[:, -1]))  # closest approach of the lowest-priority sphere
    return {
        "panel": panel,
        "method": method,
        "safety": scenario.safety,
        "d_min": {n: float(surf[:, i].min()) for i, n in enumerate(names)},
        "d_final": {n: float(surf[-1, i]) for i, n in enumerate(names)},
        "violated": {o["name"]: bool(o["violated"]) for o in res.obstacles},
        "delta_max": float(max(trace["delta"], default=0.0)),
        "status_counts": statuses,
        "ee_path": ee.tolist(),
        "obstacle_paths": {n: obs[:, i].tolist() for i, n in enumerate(names)},
        "q_final": trace["q"][-1].tolist(),
        "closest_step": k_close,
        "q_closest": trace["q"][k_close].tolist(),
    }


def run(cfg: dict[str, Any]) -> dict[str, Any]:
    from hcbf.eval.progress import parallel_map

    f11 = cfg["fig11"]
    results = parallel_map(run_panel, [{"cfg": f11, "panel": p} for p in PANELS], cfg["jobs"], "fig11 panels")
    panels = {r["panel"]: r for r in results}
    names = list(f11["obstacles"])
    red, green = names[0], names[1]
    nr, rl, cp, hc = (panels[p] for p in PANELS)
    claims = {
        # (2) equidistant: with both strict, the two closest approaches are about equal.
        "no_relaxation_equidistant": abs(nr["d_min"][red] - nr["d_min"][green]) < 0.25 * max(nr["d_min"].values()) + 1e-3,
        # (3) green comes closer than red, and closer than without relaxation.
        "relaxed_closer_to_green": rl["d_min"][green] < rl["d_min"][red] and rl["d_min"][green] < nr["d_min"][green],
        # (4) the cap keeps green out of contact.
        "cap_keeps_green_clear": cp["d_min"][green] > -1e-3,
        # (5) a high cap lets green collide.
        "high_cap_collides": hc["d_min"][green] < -1e-3,
        # red is never violated with relaxation.
        "red_never_violated": all(not panels[p]["violated"][red] for p in PANELS),
    }
    return {"panels": panels, "claims": claims, "config": f11}


def markdown(result: dict[str, Any]) -> str:
    cfg = result["config"]
    names = list(cfg["obstacles"])
    header = ["panel", "method", "beta green", "cap δmax green", *[f"d_min {n} (m)" for n in names], "δmax used",
              "steps infeasible"]
    rows = []
    for p in PANELS:
        r = result["panels"][p]
        beta = r["safety"].get("beta", {})
        cap = r["safety"].get("delta_max", {})
        rows.append([TITLES[p], r["method"], fmt(next(iter(beta.values()), None), 0) if beta else "-",
                     fmt(next(iter(cap.values()), None), 2) if cap else "-",
                     *[fmt(r["d_min"][n]) for n in names], fmt(r["delta_max"]), r["status_counts"].get("infeasible", 0)])
    out = ["## Fig. 11 (ours): 2-DOF planar arm, red (priority 0) over green (priority 1)\n\n", md_table(header, rows)]
    out.append(f"\nd_min: smallest surface distance between the end-effector sphere and each obstacle; < 0 = contact. "
               f"The barrier keeps d >= epsilon = {cfg.get('epsilon', 0.0)} m when strict; a relaxation capped at c "
               f"keeps d >= epsilon - c / gamma (gamma = {cfg['gamma']}).\n\n")
    for k, v in result["claims"].items():
        out.append(f"- `{k}`: {'holds' if v else 'does not hold'}\n")
    return "".join(out)


def figure(result: dict[str, Any]):
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    cfg = result["config"]
    lengths = [float(v) for v in cfg["link_lengths"]]
    names = list(cfg["obstacles"])
    colors = {names[0]: "tab:red", names[1]: "tab:green"}
    pts = [np.asarray(cfg["ee_start"][:2]), *[np.asarray(o["start"][:2]) for o in cfg["obstacles"].values()],
           np.zeros(2)]
    for r in result["panels"].values():
        pts.append(np.asarray(r["ee_path"]))
        pts += [np.asarray(p) for p in r["obstacle_paths"].values()]
    allp = np.vstack([np.atleast_2d(p) for p in pts])
    lo, hi = allp.min(axis=0) - 0.3, allp.max(axis=0) + 0.3
    fig, axes = plt.subplots(1, 5, figsize=(20, 4.8), sharex=True, sharey=True)

    def draw_arm(ax, q, style="k-", alpha=1.0):
        pts = arm_points(np.asarray(q), lengths)
        ax.plot(pts[:, 0], pts[:, 1], style, lw=3, alpha=alpha, solid_capstyle="round")
        ax.plot(pts[:-1, 0], pts[:-1, 1], "ko", ms=5, alpha=alpha)

    for ax, key in zip(axes, ("setup", *PANELS)):
        ax.set_aspect("equal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.plot(*cfg["ee_start"][:2], "k*", ms=10, label="goal (held)")
        if key == "setup":
            draw_arm(ax, q0_of(cfg))
            for n in names:
                o = cfg["obstacles"][n]
                ax.add_patch(Circle(o["start"][:2], o["radius"], color=colors[n], alpha=0.6,
                                    label=f"{n} (priority {o['priority']})"))
            q0 = q0_of(cfg)
            ee0 = arm_points(q0, lengths)[-1]
            ax.add_patch(Circle(ee0, cfg["ee_radius"], fill=False, color="k"))
            for n in names:
                s = np.asarray(cfg["obstacles"][n]["start"][:2])
                ax.annotate("", ee0 + 0.35 * (s - ee0), s, arrowprops={"arrowstyle": "->", "color": colors[n]})
        else:
            r = result["panels"][key]
            ee = np.asarray(r["ee_path"])
            k = r["closest_step"]
            draw_arm(ax, q0_of(cfg), "k-", alpha=0.2)
            draw_arm(ax, r["q_closest"])
            ax.plot(ee[:, 0], ee[:, 1], "b-", lw=1.5, label="end-effector path")
            ax.add_patch(Circle(ee[k], cfg["ee_radius"], fill=False, color="b", lw=1.5))
            for n in names:
                path = np.asarray(r["obstacle_paths"][n])
                ax.plot(path[:, 0], path[:, 1], ":", color=colors[n], lw=1.2)
                ax.add_patch(Circle(path[k], cfg["obstacles"][n]["radius"], color=colors[n], alpha=0.55,
                                    label=f"{n}: d_min {r['d_min'][n]:.3f} m"))
        title = TITLES[key]
        if key in cfg["panels"]:
            p = cfg["panels"][key]
            title += f"\nβ_green {p['beta']:g}" + (f", δmax cap {p['delta_max']:g}" if p.get("delta_max") else "")
        elif key == "no_relaxation":
            title += "\nplain CBF, both strict"
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (m)")
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_ylabel("y (m)")
    fig.suptitle("Fig. 11: 2-DOF planar arm, red prioritised over green; spheres chase the held end effector (Eq. 17). "
                 "Arm and spheres drawn at green's closest approach; dotted: sphere paths")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def bundle(result: dict[str, Any]) -> Bundle:
    rows = []
    for p in PANELS:
        r = result["panels"][p]
        for k, (x, y) in enumerate(r["ee_path"]):
            row = {"panel": p, "step": k + 1, "ee_x": x, "ee_y": y}
            for n, path in r["obstacle_paths"].items():
                row[f"{n}_x"], row[f"{n}_y"] = path[k]
            rows.append(row)
    b = Bundle()
    b.json["fig11.json"] = result
    b.text["fig11.csv"] = csv_text(rows)
    b.text["fig11.md"] = markdown(result)
    b.png["fig11.png"] = figure_png(figure(result))
    return b
