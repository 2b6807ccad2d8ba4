"""The paper's reported numbers, transcribed as reference data (Maithani et al.).

* ``TABLE1``: Table 1, per trajectory, 10 runs of ``(head d_rel, head v_rel, hand d_rel,
  hand v_rel, delta_max)``: averages over the instances with d < 0.6 m or v_rel < 0 (m, m/s).
* ``TABLE3``: Table 3, per scenario, 10 runs; without relaxation ``(rmse, d_min)``, with
  relaxation ``(rmse, d_min, delta_max_blue, delta_max_green)`` (m; delta in the units of the
  CBF rows, m/s). The paper marks violated cells in red; which cells are red is not recoverable
  from the text, so no per-run violation flags are transcribed - only the text's claims.
* ``FIG10_HULL``: the convex-hull areas quoted in the caption of Fig. 10.
* ``CLAIMS``: the qualitative claims our report checks.

Transcribed verbatim from the tables of the paper (numbers as printed).
"""

from __future__ import annotations

import statistics

TRAJECTORIES = ("pick_place", "circle_xy", "circle_yz", "square")
TRAJECTORY_TITLES = {
    "pick_place": "Pick & Place",
    "circle_xy": "Circular X-Y",
    "circle_yz": "Circular Y-Z",
    "square": "Square",
}
TABLE1_FIELDS = ("head_d_rel", "head_v_rel", "hand_d_rel", "hand_v_rel", "delta_max")

TABLE1: dict[str, list[tuple[float, float, float, float, float]]] = {
    "pick_place": [
        (0.759, -0.113, 0.655, -0.136, 0.253),
        (0.715, -0.160, 0.594, -0.213, 0.368),
        (0.732, -0.141, 0.633, -0.174, 0.479),
        (0.690, -0.164, 0.654, -0.209, 0.585),
        (0.798, -0.151, 0.804, -0.236, 1.011),
        (0.757, -0.146, 0.731, -0.159, 0.462),
        (0.758, -0.139, 0.622, -0.260, 0.877),
        (0.734, -0.095, 0.726, -0.127, 0.443),
        (0.806, -0.082, 0.707, -0.131, 0.329),
        (0.754, -0.089, 0.629, -0.139, 0.704),
    ],
    "circle_xy": [
        (0.711, -0.170, 0.579, -0.136, 0.337),
        (0.711, -0.154, 0.617, -0.177, 0.309),
        (0.776, -0.227, 0.623, -0.242, 0.750),
        (0.723, -0.233, 0.589, -0.206, 0.588),
        (0.678, -0.179, 0.569, -0.137, 0.413),
        (0.733, -0.164, 0.601, -0.250, 0.447),
        (0.762, -0.161, 0.592, -0.148, 0.355),
        (0.747, -0.158, 0.555, -0.136, 0.593),
        (0.747, -0.133, 0.520, -0.074, 0.232),
        (0.689, -0.115, 0.589, -0.187, 0.372),
    ],
    "circle_yz": [
        (0.659, -0.121, 0.605, -0.149, 0.398),
        (0.654, -0.130, 0.634, -0.157, 0.358),
        (0.717, -0.126, 0.622, -0.151, 0.556),
        (0.710, -0.143, 0.570, -0.096, 0.223),
        (0.692, -0.129, 0.576, -0.137, 0.457),
        (0.688, -0.083, 0.607, -0.132, 0.557),
        (0.679, -0.097, 0.635, -0.170, 0.527),
        (0.687, -0.109, 0.640, -0.163, 0.490),
        (0.762, -0.138, 0.699, -0.208, 0.654),
        (0.774, -0.108, 0.687, -0.173, 0.541),
    ],
    "square": [
        (0.719, -0.143, 0.570, -0.149, 0.720),
        (0.642, -0.128, 0.553, -0.189, 0.722),
        (0.643, -0.146, 0.605, -0.196, 0.819),
        (0.679, -0.110, 0.515, -0.111, 0.346),
        (0.670, -0.117, 0.575, -0.154, 0.539),
        (0.634, -0.117, 0.529, -0.120, 0.467),
        (0.670, -0.111, 0.543, -0.114, 0.376),
        (0.591, -0.082, 0.628, -0.112, 0.196),
        (0.614, -0.116, 0.528, -0.127, 0.671),
        (0.656, -0.098, 0.601, -0.089, 0.430),
    ],
}

SCENARIOS = ("easy", "medium", "hard")
#: Without relaxation variable (plain CBF): per scenario, 10 x (rmse, d_min).
TABLE3_CBF: dict[str, list[tuple[float, float]]] = {
    "easy": [
        (0.2452, 0.2491), (0.2654, 0.2537), (0.245, 0.247), (0.4067, 0.2572), (0.2575, 0.2246),
        (0.3259, 0.2477), (0.3448, 0.2553), (0.5553, 0.2181), (0.2627, 0.2575), (0.375, 0.2464),
    ],
    "medium": [
        (0.3763, 0.1671), (0.35, 0.2), (0.321, 0.1631), (0.1524, 0.1933), (0.3377, 0.192),
        (0.5866, 0.2), (0.5352, 0.2082), (0.3328, 0.2239), (0.3542, 0.1768), (0.1879, 0.2073),
    ],
    "hard": [
        (0.5456, 0.0838), (0.3398, 0.1047), (0.0464, 0.1905), (0.5547, 0.0812), (0.6028, 0.1209),
        (0.5726, 0.1741), (0.6664, 0.1401), (0.5074, 0.1245), (0.0786, 0.1791), (0.0865, 0.2054),
    ],
}
#: With relaxation variable (hierarchical CBF): 10 x (rmse, d_min, delta_max blue, delta_max green).
TABLE3_HCBF: dict[str, list[tuple[float, float, float, float]]] = {
    "easy": [
        (0.46, 0.241, 0.0014, 0.0212),
        (0.64, 0.156, 0.0, 0.030),
        (0.275, 0.243, 0.0033, 0.0089),
        (0.406, 0.203, 0.019, 0.074),
        (0.56, 0.169, 0.120, 0.0671),
        (0.35, 0.14, 0.0172, 0.1157),
        (0.38, 0.192, 0.0131, 0.128),
        (0.549, 0.202, 0.0083, 0.037),
        (0.54, 0.1483, 0.051, 0.108),
        (0.421, 0.237, 0.0115, 0.0118),
    ],
    "medium": [
        (0.559, 0.123, 0.345, 0.271),
        (0.409, 0.1137, 0.268, 0.277),
        (0.714, 0.129, 0.0276, 0.2432),
        (0.697, 0.119, 0.038, 0.2288),
        (0.52, 0.103, 0.126, 0.252),
        (0.281, 0.101, 0.077, 0.179),
        (0.447, 0.1707, 0.0, 0.025),
        (0.728, 0.146, 0.184, 0.071),
        (0.710, 0.166, 0.0468, 0.0244),
        (0.659, 0.136, 0.1030, 0.1760),
    ],
    "hard": [
        (0.6659, 0.1046, 0.091, 0.169),
        (0.769, 0.105, 0.08, 0.228),
        (0.679, 0.0921, 0.0571, 0.564),
        (0.7398, 0.0763, 0.29, 0.30),
        (0.720, 0.105, 0.1056, 0.1920),
        (0.63, 0.106, 0.197, 0.4683),
        (0.739, 0.1159, 0.0850, 0.2057),
        (0.751, 0.102, 0.173, 0.208),
        (0.627, 0.037, 0.125, 0.0269),
        (0.726, 0.108, 0.189, 0.366),
    ],
}

#: Fig. 10 caption: "The hand spans a larger convex hull (0.8100 vs. 0.2987)".
FIG10_HULL = {"hand": 0.8100, "head": 0.2987}

#: Section 5.2: solver time per QP and control cycle on an i7-13700K.
TIMING_MS = {"solver": 0.16, "cycle": 16.6}

CLAIMS = {
    "table3_hcbf_red": (
        "the Hierarchical-CBF controller consistently avoided collisions with the red (highest-"
        "priority) obstacle"
    ),
    "table3_hcbf_lower": (
        "when constraint violations occurred, they were limited to the lower priority blue or green"
        " obstacles"
    ),
    "table3_cbf": (
        "the baseline CBF approach encountered constraint violations, including contacts with "
        "higher-priority obstacles"
    ),
    "table1_head_farther": (
        "the head stays farther from the end effector than the hand (Table 1, Fig. 10)"
    ),
    "fig10_hull": (
        "the hand spans a larger convex hull than the head in the (distance, v_rel) plane"
    ),
    "fig11": (
        "no relaxation: equidistant path; green relaxed: closer to green; a cap limits how close "
        "green gets; a high cap lets green collide"
    ),
    "fig3": (
        "without prioritisation the QP can have no solution (numerical coverage test)"
    ),
}


def table1_summary() -> dict[str, dict[str, dict[str, float]]]:
    """Per trajectory and field: mean and sample standard deviation over the paper's 10 runs."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for name, rows in TABLE1.items():
        out[name] = {}
        for i, f in enumerate(TABLE1_FIELDS):
            col = [r[i] for r in rows]
            out[name][f] = {"mean": statistics.fmean(col), "sd": statistics.stdev(col)}
    return out


def table3_summary() -> dict[str, dict[str, dict[str, float]]]:
    """Per scenario and method: mean / median of RMSE and d_min, mean delta_max (hcbf)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for sc in SCENARIOS:
        cbf = TABLE3_CBF[sc]
        hcbf = TABLE3_HCBF[sc]
        out[sc] = {
            "cbf": {
                "rmse_mean": statistics.fmean(r[0] for r in cbf),
                "rmse_median": statistics.median(r[0] for r in cbf),
                "d_min_mean": statistics.fmean(r[1] for r in cbf),
                "d_min_median": statistics.median(r[1] for r in cbf),
            },
            "hcbf": {
                "rmse_mean": statistics.fmean(r[0] for r in hcbf),
                "rmse_median": statistics.median(r[0] for r in hcbf),
                "d_min_mean": statistics.fmean(r[1] for r in hcbf),
                "d_min_median": statistics.median(r[1] for r in hcbf),
                "delta_max_blue_mean": statistics.fmean(r[2] for r in hcbf),
                "delta_max_green_mean": statistics.fmean(r[3] for r in hcbf),
            },
        }
    return out
