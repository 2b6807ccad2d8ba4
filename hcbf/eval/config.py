"""Every parameter of the experiments that the paper leaves open, in one place.

The paper (Maithani et al., Sections 4-4.1, Tables 1-3, Figs. 3, 7-11) states the scenario
dynamics of Table 2, the filter weights of Section 4.1 and the qualitative set-ups of Table 1
and Fig. 11, but not durations, radii, task geometry, the person's motion, or the 2-DOF arm.
Each such choice is a key below, with the reason for its value. ``hcbf eval ... --config
FILE.yaml`` deep-merges a YAML/JSON file over these defaults (same nesting), so a reader can
change any of them without editing code; the merged configuration is written into every
result JSON (``"config"``), so every number in ``docs/results.md`` names its inputs. A key the
defaults do not have, at any depth, is an error with a did-you-mean (``check_config``; the few
open and optional keys are listed in ``OPEN``, ``NAMED`` and ``OPTIONAL``).

Values that the paper *does* state are marked ``# paper``; everything else is ``# ours``.
"""

from __future__ import annotations

import copy
import fnmatch
from pathlib import Path
from typing import Any

from services.scenario import DEFAULT_TRAJECTORY, TABLE2_SPHERES
from shared.config_errors import UnknownKeyError, check_keys, join_key, read_document

DEFAULTS: dict[str, Any] = {
    # Worker processes (spawn start method). The machines here have 2 cores.
    "jobs": 2,
    # ``hcbf eval all`` only: besides Table 3 at its default size (the paper's 10 seeds), the
    # report summarises the same experiment over this many seeds (seeds 0..9 are the same runs),
    # because 10 runs per cell give violation-rate intervals of [0, 0.28] at best. 0 disables.
    "report": {"table3_seeds": 100},
    # ------------------------------------------------------------------------------------
    "table3": {
        "seeds": 10,  # paper: 10 runs per scenario. Seed s draws the start positions (Table 2 ranges).
        "first_seed": 0,  # ours: runs use seeds first_seed .. first_seed + seeds - 1
        "scenarios": ["easy", "medium", "hard"],  # paper, Table 2
        # paper: without / with relaxation variable; ours: the lexicographic mode (issue 12)
        "methods": ["cbf", "hcbf", "lexicographic"],
        "duration": 20.0,  # ours (s): the paper gives no run length. 20 s lets even the Easy
        # spheres (start 0.75-1.2 m away at 0.05 m/s) reach the arm.
        "dt": 0.01,  # ours (s): control/integration step of the in-process loop (100 Hz).
        # ours: the task while the spheres chase the end effector; the paper does not say which.
        "trajectory": dict(DEFAULT_TRAJECTORY),
        # ours: sphere radii (m); the paper does not state them (services.scenario.TABLE2_SPHERES).
        "radii": {name: radius for name, _prio, radius in TABLE2_SPHERES},
        # ours: robot link sphere radii (m) for fr3_link2..7; null = shared.robot.model defaults.
        "link_radii": None,
        # paper: gamma 1.0, beta blue 500 / green 250, performance weight 200 (Section 4.1).
        # ours: the paper's velocity-level barrier (the services' acceleration-aware one is off)
        "safety": {"gamma": 1.0, "beta": {1: 500.0, 2: 250.0}, "performance_weight": 200.0, "epsilon": 0.0,
                   "acceleration_aware": {}},
        # ours: confidence level of the violation-rate intervals (Wilson score interval).
        "ci_level": 0.95,
        # ours: how many seeds the Markdown table in the paper's layout shows (paper: 10).
        "layout_rows": 10,
    },
    # ------------------------------------------------------------------------------------
    # The simulated person of Table 1 / Figs. 7-10 (hcbf.eval.human). The paper's person was
    # real and "instructed to vary the position of their head and hand randomly"; we simulate
    # someone standing across the table from the robot who reaches for the tool with one hand,
    # pauses, leans in to look, and shifts their weight. Coordinates: robot base frame, z = 0
    # is the table top the robot stands on, +x points from the robot towards the person.
    # Calibration (the only one): the standing distance and the pause/hold durations were set
    # once, on 3 runs per task, so that the person spends roughly as much time near the tool
    # as the paper's Table 1 distances suggest (head ~0.7 m, hand ~0.5-0.6 m on average);
    # Table 1's d_rel is therefore mostly a property of this model, not a test of the filter.
    "human": {
        "stand_x": [1.10, 1.30],  # torso reference x (m): across a ~1 m deep bench from the robot
        "stand_y": [-0.25, 0.25],  # torso reference y (m) at the start
        "shift_y": [-0.30, 0.30],  # range of later sideways weight shifts (m)
        "shift_interval": [3.0, 8.0],  # s between weight shifts
        "shift_speed": [0.10, 0.40],  # peak torso speed of a shift (m/s); walking-pace < 1.6
        "head_offset": [0.0, 0.0, 0.75],  # head above the torso point (m): standing at a bench
        "shoulder_offset": [-0.05, -0.20, 0.50],  # right shoulder (m)
        "hand_rest_offset": [-0.15, -0.25, 0.10],  # hand resting at the table edge (m)
        "arm_reach": 0.80,  # max shoulder-to-hand distance (m): adult arm plus a little trunk lean
        "lean_max": 0.40,  # max head displacement from upright when leaning in (m)
        # ISO 13855 approach speeds: 1.6 m/s body (head, torso), 2.0 m/s hand/arm. Hard caps.
        "v_body_max": 1.6,
        "v_hand_max": 2.0,
        "hand_pause": [1.0, 4.0],  # s the hand rests between reaches
        "hand_reach_speed": [0.3, 1.2],  # peak speed of a reach (m/s), minimum-jerk profile
        "hand_retract_speed": [0.3, 0.8],  # peak speed of the retraction (m/s)
        "hand_hold": [0.3, 1.5],  # s the hand stays at the tool
        "hand_gap": [-0.02, 0.20],  # intended surface gap to the tool at the end of a reach (m);
        # negative = the person means to touch it
        "hand_follow": 0.5,  # probability that the hand follows the moving tool while holding
        "hand_follow_speed": 0.3,  # m/s cap while following
        "head_pause": [1.5, 5.0],  # s upright between leans
        "head_lean_speed": [0.10, 0.40],  # peak speed of a lean (m/s)
        "head_hold": [0.5, 3.0],  # s leaned in
        "head_lean_depth": [0.10, 0.35],  # how far the head moves towards the tool (m)
        "head_min_distance": 0.30,  # the lean stops this far (centre to tool centre, m)
        "head_with_reach": 0.5,  # probability that a reach also starts a lean (looking at the tool)
        "sway_amplitude": 0.005,  # m, postural sway
        "sway_frequency": [0.15, 0.40],  # Hz
    },
    # ------------------------------------------------------------------------------------
    # ours: issue 9's comparison of the filter's geometry against the real robot (hcbf.eval.geometry)
    "geometry": {
        "seeds": 10,  # per Table 3 scenario, each run with paper and fr3_hand
        "fast_hand_latencies": [0.05, 0.1],  # camera latency (s) of the fast-hand runs (30 Hz)
    },
    # ------------------------------------------------------------------------------------
    "table1": {
        "runs": 10,  # paper: 10 runs per trajectory
        "first_seed": 0,
        "duration": 30.0,  # ours (s)
        "dt": 0.01,  # ours (s)
        # ours: the four Table 1 tasks, with services.controller.trajectories defaults.
        "trajectories": {
            "pick_place": {"type": "pick_place"},
            "circle_xy": {"type": "circle_xy"},
            "circle_yz": {"type": "circle_yz"},
            "square": {"type": "square"},
        },
        # paper: "barrier functions between the end-effector and the human head and hand" -
        # one robot sphere at the flange. Its radius (m) is ours: it encloses a Franka Hand.
        "ee_radius": 0.10,
        "head_radius": 0.12,  # ours (m): ~ half a head length
        "hand_radius": 0.06,  # ours (m): a hand around the palm
        # ours: the paper gives no beta or gamma for the experiment; we reuse Section 4.1's
        # gamma 1.0 / performance weight 200 and the lower (green) weight 250 for the hand.
        "safety": {"gamma": 1.0, "beta": {1: 250.0}, "performance_weight": 200.0, "epsilon": 0.0,
                   "acceleration_aware": {}},
        "roi_distance": 0.6,  # paper: instances with d < 0.6 m or v_rel < 0 are averaged
        # paper: the hierarchical filter; ours (issue 12): the same runs with the other methods too
        "methods": ["hcbf", "cbf", "lexicographic"],
    },
    # ------------------------------------------------------------------------------------
    "fig10": {
        "runs_per_trajectory": 10,  # paper: 40 runs = 4 trajectories x 10 (same runs as Table 1)
        "roi_distance": 0.6,  # paper: ROI x < 0.6 m, y < 0 m/s
        "plot_every": 20,  # ours: scatter every 20th sample (the hulls use all of them)
    },
    # ------------------------------------------------------------------------------------
    # Fig. 11: a 2-DOF planar arm (z-axis revolute joints, links along x) holding its end
    # effector at a goal while two spheres (red, priority 0; green, priority 1) chase it from
    # two sides with the spring-damper of Eq. 17. Geometry, speeds, gamma and epsilon are ours
    # (the paper gives none). Why gamma 4 and epsilon 0.2: a relaxed row enforces
    # dh/dt >= -gamma h - delta = -gamma (h + delta / gamma), so a cap c on delta keeps
    # h >= -c / gamma, i.e. a surface gap of at least epsilon - c / gamma. With the paper's cap
    # 0.6 that is 0.2 - 0.15 = 0.05 m (green kept clear, panel 4); a cap of 3 allows
    # 0.2 - 0.75 < 0 (contact, panel 5). With epsilon = 0 no cap could keep green clear.
    "fig11": {
        "link_lengths": [1.0, 1.0],  # m
        "ee_start": [0.9, 0.5, 0.0],  # m, also the held goal; q0 by inverse kinematics
        "v_max": 2.0,  # rad/s joint speed limit
        "ee_radius": 0.05,  # m
        "obstacles": {
            # optional "velocity": [vx, vy, 0] makes an obstacle move in a straight line instead
            "red": {"priority": 0, "radius": 0.15, "start": [0.3, 0.55, 0.0]},
            "green": {"priority": 1, "radius": 0.15, "start": [0.95, -0.1, 0.0]},
        },
        "spring": {"k": 6.0, "b": 0.2, "vmax": 0.8},  # Eq. 17 constants, vmax in m/s
        "gamma": 4.0,
        "epsilon": 0.2,  # m, the safety margin of Eq. 11
        "performance_weight": 200.0,
        "duration": 1.5,  # s: until the spheres have met the end effector
        "dt": 0.01,  # s
        # The five panels: (1) set-up, (2) no relaxation, (3) green relaxed, (4) green relaxed
        # with its delta capped at 0.6 (paper), (5) a high cap. Panels 4-5 use a cheap beta so
        # that only the cap limits the relaxation.
        "panels": {
            "relaxed": {"beta": 1000.0},
            "capped": {"beta": 5.0, "delta_max": 0.6},
            "high_cap": {"beta": 5.0, "delta_max": 3.0},
        },
    },
    # ------------------------------------------------------------------------------------
    # Fig. 3's numerical coverage test: random obstacle configurations around the FR3 and one
    # QP each, plain CBF (Eq. 14) vs hierarchical (Eq. 15), 18 CBF rows + joint box.
    "coverage": {
        "samples": 2000,  # per configuration set
        "seed": 0,
        "configurations": ["q0", "random"],  # start configuration of the sims, and uniform q
        # surface gap (barrier value h) of each sphere to the random robot sphere it is placed
        # next to (m), >= 0 as in Lemma 1 (x(t) in the safe set); a neighbouring link sphere
        # can still be closer, so a few samples start with some h slightly below 0
        "gap": [0.0, 0.15],
        "speed": [0.0, 0.15],  # sphere speed towards the end effector (m/s), Table 2's range
        "dt": 0.01,  # the sims' acceleration window: box = +-a_max dt around dq = 0
        "radii": {name: radius for name, _prio, radius in TABLE2_SPHERES},
        "safety": {"gamma": 1.0, "beta": {1: 500.0, 2: 250.0}, "performance_weight": 200.0},
        "nominal_speed": 0.5,  # rad/s scale of the random performance command
    },
    # ------------------------------------------------------------------------------------
    # Issue 12: scenarios of our own where priority matters (hcbf.eval.scenarios).
    "scenarios": {
        "names": ["head_sweep", "leaning", "squeeze"],
        "methods": ["cbf", "hcbf", "lexicographic"],
        "seeds": 5,  # ours: runs per cell; each seed shifts every part's waypoints by <= jitter
        "first_seed": 0,
        "jitter": 0.03,  # m
        "duration": 15.0,  # s
        "dt": 0.01,
        # the measurement the issue starts from: the paper's weights
        "safety": {"gamma": 1.0, "beta": {1: 500.0, 2: 250.0}, "performance_weight": 200.0},
        "setups": {
            "paper": {"geometry": "paper", "epsilon": 0.0, "perception": {}, "safety": {"acceleration_aware": {}}},
            # the services' geometry, margin and barrier, a 30 Hz camera 50 ms late with 3 mm noise
            "fr3_hand": {"geometry": "fr3_hand", "epsilon": 0.02,
                         "perception": {"rate_hz": 30.0, "latency_s": 0.05, "noise_m": 0.003}},
        },
    },
    # ------------------------------------------------------------------------------------
    # Issue 12: the fidelity follow-ups of the independent read of results.md (hcbf.eval.fidelity),
    # each a Table 3 variant (same scenarios and task) with fewer seeds than Table 3.
    "fidelity": {
        "seeds": 10,
        "methods": ["cbf", "hcbf", "lexicographic"],
        # the paper states gamma 1.0; the RMSE ordering of the methods may depend on it
        "gammas": [0.5, 1.0, 2.0, 4.0],
        # equal radii: the blue/green ordering without the radius difference (ours: blue's 0.07)
        "equal_radius": 0.07,
        # two priority-0 spheres (red and blue, blue starting opposite red about the end effector so
        # they close in from both sides) and a capped green: exercises the secondary stage
        "two_heads": {"priorities": {"red": 0, "blue": 0, "green": 1}, "delta_max": {1: 0.01},
                      "mirror": {"blue": "red"}},
        # Table 3 on the services' set-up: capsule geometry, epsilon 0.02, the acceleration-aware
        # barrier on level 0, a 30 Hz camera 50 ms late with 3 mm noise and the reaction margin
        "fr3_hand": {"geometry": "fr3_hand", "epsilon": 0.02, "acceleration_aware": {0: True},
                     "perception": {"rate_hz": 30.0, "latency_s": 0.05, "noise_m": 0.003}},
    },
    # ------------------------------------------------------------------------------------
    # Issue 9 / 12: a fast hand (priority 0) seen by a 30 Hz camera with latency; the old margin
    # rule (legacy) against the reaction-time margin, with and without the acceleration-aware
    # barrier (hcbf.eval.fast_hand, built on hcbf/scenarios/fast_hand.yaml).
    "fast_hand": {
        "speeds": [1.0, 1.5, 2.0],  # m/s of the approach
        "latencies": [0.05, 0.1],  # s
        "stop_x": [0.40, 0.50],  # where the hand stops (m; the robot's hand is near x = 0.47)
        "margins": ["legacy", "reaction"],
        "braking": [False, True],
        "method": "hcbf",
    },
    # ------------------------------------------------------------------------------------
    # Figs. 7-9: one long run with the simulated person, plus the same run with nobody there.
    "timeseries": {
        "seed": 3,
        "duration": 40.0,  # s
        "dt": 0.01,
        "trajectory": {"type": "pick_place"},  # has rests, like the paper's t > 42 s
    },
}


def deep_merge(base: dict, override: dict) -> dict:
    """``base`` updated recursively by ``override`` (new dict; lists and scalars replace).

    A section whose ``type`` changes is replaced, not merged: ``trajectory: {type: square}`` over
    the default circle must not keep the circle's ``center``/``radius`` (the square's builder
    would reject them, or worse, use them). Without ``type`` it merges (``{period: 6}`` keeps the
    default circle's other keys).
    """
    out = copy.deepcopy(base)
    for key, value in (override or {}).items():
        old = out.get(key)
        if isinstance(value, dict) and isinstance(old, dict) and value.get("type", old.get("type")) == old.get("type"):
            out[key] = deep_merge(old, value)
        else:
            out[key] = copy.deepcopy(value)
    return out


#: Sections whose keys are names or levels chosen by the user, or whose content is checked by its
#: own strict loader when the runs are built (``safety``: services.safety.params; ``trajectory``:
#: services.controller.trajectories; ``perception``: services.scenario): any key is accepted here.
#: An empty default (``{}``) or a ``None`` default is open too.
OPEN = ("*.safety", "*.trajectory", "*.trajectories", "*.radii", "*.perception", "*.acceleration_aware",
        "*.delta_max", "*.priorities", "*.mirror")
#: Mappings of named entries (any name), each entry with these keys.
NAMED = {
    "fig11.obstacles": ("priority", "radius", "start", "velocity"),
    "fig11.panels": ("beta", "delta_max"),
    "scenarios.setups": ("geometry", "epsilon", "perception", "safety"),
}
#: Optional keys read when present (``.get``) but absent from DEFAULTS.
OPTIONAL = {
    "report": ("note",),
    "table3": ("mirror", "priorities", "geometry", "perception"),
}


def _is_open(path: str) -> bool:
    return any(fnmatch.fnmatchcase(path, pattern) for pattern in OPEN)


def check_config(raw: Any, default: Any = DEFAULTS, path: str = "") -> None:
    """Raise ``UnknownKeyError`` for a key of ``raw`` (at any depth) that ``default`` does not have.

    Values replace the defaults as before (``deep_merge``); only the key names are checked here, a
    value of the wrong type is reported by the experiment that reads it.
    """
    if not isinstance(raw, dict) or not isinstance(default, dict) or not default or _is_open(path):
        return
    if path in NAMED:
        for name, entry in raw.items():
            if isinstance(entry, dict):
                check_config(entry, dict.fromkeys(NAMED[path]), join_key(path, str(name)))
        return
    known = [*default, *OPTIONAL.get(path, ())]
    check_keys(raw, known, path, what="key" if path else "section")
    for key, value in raw.items():
        check_config(value, default.get(key), join_key(path, key))


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict[str, Any]:
    """The defaults, merged with the YAML/JSON file ``path`` and then ``overrides``.

    Unknown keys (in any section, see :func:`check_config`) and syntax errors are ``ValueError``s
    naming the file, e.g. ``cfg.yaml: unknown key 'table3.sedes' (did you mean 'seeds'?)``.
    """
    cfg = copy.deepcopy(DEFAULTS)
    if path is not None:
        raw = read_document(path)
        if raw is not None and not isinstance(raw, dict):
            raise ValueError(f"{path}: the eval config must be a mapping")
        try:
            check_config(raw or {})
        except UnknownKeyError as exc:
            raise UnknownKeyError(exc.path, f"{path}: {exc.message}") from None
        cfg = deep_merge(cfg, raw or {})
    if overrides:
        check_config(overrides)
        cfg = deep_merge(cfg, overrides)
    return cfg


def jsonable(value: Any) -> Any:
    """Config/results with int dict keys and tuples made JSON-friendly (keys as strings)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        try:
            return value.item()
        except (AttributeError, ValueError):
            pass
    return value
