"""Benchmark of the whole safety step: kinematics, Jacobians, rows, joint box and the QP.

Cases (random states from a fixed seed, each timed call being one full ``SafetyStep``):

* ``paper``: the FR3 with the paper's 6 link spheres and 3 obstacles (18 CBF rows + box), the
  obstacles placed at random within reach of the robot, so some cycles need the QP and some
  take the fast path (no row violated by the clipped performance command).
* ``paper_active``: the same, but every state has a row violated by the performance command,
  so every call solves the QP: the cost when someone is in the way.
* ``large``: 3 people x 20 body spheres against 7 link spheres (420 CBF rows + box). Each person
  is a standing body (head priority 0, hands priority 2, the rest priority 1) placed 0.35-1.0 m
  from the robot's base axis, facing it, with the hands reaching towards the robot.
* ``fr3_hand`` / ``fr3_hand_active``: ``paper`` / ``paper_active`` with the services' default
  geometry (12 capsules); ``fr3_hand_table``: ``fr3_hand`` with a static plane 0.1 m below the
  base (24 strict environment rows: a cell's table).

Every case runs the services' default filter mode (``services.safety.config.FilterSection``);
the other modes are extra cases ``<case>:<mode>`` on the same states (``paper_active``,
``fr3_hand_active`` and ``large``), so their cost is reported beside the default's. Each case
names its ``mode``.

Per case: ``median_us`` / ``p99_us`` / ``max_us`` of the whole step; ``stages`` (calls per
filter stage) and ``stage_us`` (per stage: ``median``, ``p99`` and the median
``python_overhead``); ``python_overhead_us``, the median over all calls of the step's wall time
minus the time inside ProxSuite's init/update/solve calls (``FilterResult.qp_us``);
``proxsuite_iterations`` (mean / median / p99 of ProxSuite's outer iterations per call, and the
median per stage: a measure of the solver's work that the machine's load does not change; it
varies by ~2 % between runs of the same code, as ProxSuite's last digits do);
``alloc_bytes_per_call`` and ``alloc_peak_bytes`` from separate, untimed tracemalloc passes over
the same states after the timed one (:func:`_allocations`: net growth per call, 0 without
growth, and the largest transient peak of one call).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from services.safety.barrier import SphereObstacles
from services.safety.environment import Environment
from services.safety.filter import MODES
from services.safety.step import SafetyStep
from shared.robot.model import DEFAULT_LINK_RADII, RobotModel, fr3_link_spheres


@dataclass
class Case:
    name: str
    model: RobotModel
    obstacles_per_state: int
    force_active: bool
    people: bool = False
    mode: str | None = None  # None: the services' default
    #: Static obstacles (``services.safety.environment`` config entries); none by default.
    environment: tuple = ()

    @property
    def label(self) -> str:
        return self.name if self.mode is None else f"{self.name}:{self.mode}"


# A standing person as 20 spheres in its own frame (x towards the robot, z up, m): head, neck,
# 4 torso, 2 x (shoulder, upper arm, elbow, forearm, wrist, hand), 2 hips. Priority by part.
_BODY = [
    ((0.0, 0.0, 1.65), 0.11, 0), ((0.0, 0.0, 1.50), 0.07, 1),
    ((0.0, 0.0, 1.35), 0.15, 1), ((0.0, 0.0, 1.20), 0.15, 1), ((0.0, 0.0, 1.05), 0.14, 1), ((0.0, 0.0, 0.92), 0.14, 1),
    *[((0.0, s * 0.20, 1.42), 0.07, 1) for s in (-1, 1)],
    *[((0.10, s * 0.24, 1.30), 0.06, 1) for s in (-1, 1)],
    *[((0.22, s * 0.22, 1.22), 0.05, 1) for s in (-1, 1)],
    *[((0.33, s * 0.18, 1.17), 0.05, 1) for s in (-1, 1)],
    *[((0.44, s * 0.14, 1.12), 0.04, 1) for s in (-1, 1)],
    *[((0.52, s * 0.12, 1.10), 0.05, 2) for s in (-1, 1)],
    *[((0.0, s * 0.10, 0.80), 0.10, 1) for s in (-1, 1)],
]
assert len(_BODY) == 20


def _person(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body spheres of one person standing near the robot, facing it (base frame)."""
    yaw = rng.uniform(-np.pi, np.pi)
    dist = rng.uniform(0.35, 1.0) + 0.55  # torso centre from the base axis; hands reach ~0.5 m
    centre = np.array([dist * np.cos(yaw), dist * np.sin(yaw), rng.uniform(-0.85, -0.55)])
    facing = yaw + np.pi  # x of the person points at the robot
    c, s = np.cos(facing), np.sin(facing)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    offsets = np.array([b[0] for b in _BODY])
    return centre + offsets @ R.T, np.array([b[1] for b in _BODY]), np.array([b[2] for b in _BODY])


def _people_state(rng: np.random.Generator, model: RobotModel, people: int):
    q = model.random_configuration(rng, margin=0.2)
    kin = model.compute(q)
    parts = [_person(rng) for _ in range(people)]
    positions = np.vstack([p[0] for p in parts])
    radii = np.concatenate([p[1] for p in parts])
    priorities = np.concatenate([p[2] for p in parts])
    velocities = rng.normal(scale=0.2, size=positions.shape)
    obstacles = SphereObstacles(positions, velocities, radii, priorities)
    return q, kin, rng.normal(scale=0.5, size=model.n), obstacles


def _random_state(rng: np.random.Generator, model: RobotModel, k: int):
    q = model.random_configuration(rng, margin=0.2)
    kin = model.compute(q)
    anchor = kin.sphere_positions[rng.integers(0, len(kin.sphere_positions), size=k)]
    direction = rng.normal(size=(k, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radii = rng.uniform(0.03, 0.12, size=k)
    dist = rng.uniform(0.05, 0.5, size=k) + radii + 0.09
    positions = anchor + direction * dist[:, None]
    velocities = rng.normal(scale=0.2, size=(k, 3))
    priorities = rng.integers(0, 3, size=k)
    priorities[0] = 0
    obstacles = SphereObstacles(positions, velocities, radii, priorities)
    qdot_perf = rng.normal(scale=0.5, size=model.n)
    return q, kin, qdot_perf, obstacles


def build(case: Case, samples: int, seed: int) -> tuple[SafetyStep, list]:
    """The case's safety step (services' default config, the case's mode) and its states."""
    from services.safety.config import FilterSection

    rng = np.random.default_rng(seed)
    cfg = FilterSection().to_filter_config()
    if case.mode is not None:
        cfg.mode = case.mode
    step = SafetyStep(case.model, cfg, environment=Environment.from_config(list(case.environment)))
    states = []
    while len(states) < samples:
        if case.people:
            q, kin, qdot_perf, obstacles = _people_state(rng, case.model, case.obstacles_per_state // len(_BODY))
        else:
            q, kin, qdot_perf, obstacles = _random_state(rng, case.model, case.obstacles_per_state)
        if case.force_active:
            # Push the performance command into the closest obstacle so the QP must act.
            r = step(q, qdot_perf, obstacles, kin=kin)
            if r.stage == "fast":
                continue
        states.append((q, qdot_perf, obstacles))
    return step, states


def _allocations(step: SafetyStep, states: list, passes_of: int = 500) -> tuple[float, int]:
    """``(net bytes per call, largest peak of one call)`` from tracemalloc, untimed.

    Two passes over the first ``passes_of`` states under tracemalloc: the first settles what a
    call replaces (caches, free lists: allocated before tracing, replaced during it), the
    second is measured. Net: traced memory after the second pass minus before it, per call (0
    when a call keeps nothing: no growth). Peak: per call of the second pass, the traced peak
    during the call above the level before it (its transient working memory), the largest.
    Traced are the Python heap and NumPy's buffers, not ProxSuite's or numba's own C
    allocations."""
    import gc
    import tracemalloc

    states = states[:passes_of]
    gc.collect()
    tracemalloc.start()
    try:
        for q, qdot_perf, obstacles in states:
            step(q, qdot_perf, obstacles)
        gc.collect()
        start = tracemalloc.get_traced_memory()[0]
        peak = 0
        for q, qdot_perf, obstacles in states:
            before = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            step(q, qdot_perf, obstacles)
            peak = max(peak, tracemalloc.get_traced_memory()[1] - before)
        gc.collect()
        end = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    return (end - start) / max(1, len(states)), int(peak)


def run_case(case: Case, samples: int, seed: int) -> dict:
    """Time one case. Per call: the wall time of the whole ``SafetyStep`` call (``times``) and
    its ``python_overhead``: that time minus the time inside ProxSuite (``FilterResult.qp_us``:
    its init/update and solve calls; 0 on the fast path), i.e. everything the step does in
    Python and the compiled kernels (kinematics, box, rows, QP set-up, checks, result)."""
    step, states = build(case, samples, seed)
    cfg = step.config
    step.filter.warm_up()  # as the safety service does before its loop
    for q, qdot_perf, obstacles in states[: min(50, samples)]:  # warm-up: allocate QP objects
        step(q, qdot_perf, obstacles)
    times = np.empty(samples)
    overhead = np.empty(samples)
    iterations = np.empty(samples)
    qps = np.empty(samples)
    guessed = np.empty(samples)
    dual = np.empty(samples)
    stages: dict[str, int] = {}
    by_stage: dict[str, list[int]] = {}
    for i, (q, qdot_perf, obstacles) in enumerate(states):
        t0 = time.perf_counter_ns()
        result = step(q, qdot_perf, obstacles)
        times[i] = (time.perf_counter_ns() - t0) / 1e3
        overhead[i] = times[i] - result.qp_us
        iterations[i] = result.iterations
        qps[i], guessed[i], dual[i] = result.qps, result.guessed, result.dual
        stages[result.stage] = stages.get(result.stage, 0) + 1
        by_stage.setdefault(result.stage, []).append(i)
    alloc_net, alloc_peak = _allocations(step, states)
    m = len(case.model.sphere_names)
    return {
        "name": case.label,
        "mode": cfg.mode,
        "geometry": case.model.geometry.name,
        "primitives": m,
        "constraints": m * case.obstacles_per_state,
        "box": case.model.n,
        "n": case.model.n,
        "samples": samples,
        "median_us": float(np.median(times)),
        "p99_us": float(np.percentile(times, 99)),
        "max_us": float(times.max()),
        "python_overhead_us": float(np.median(overhead)),
        "proxsuite_iterations": {
            "mean": float(iterations.mean()),
            "median": float(np.median(iterations)),
            "p99": float(np.percentile(iterations, 99)),
        },
        # QPs posed per call, the share a guessed active set answered and the share the dual
        # active-set method answered or proved infeasible (neither calls ProxSuite).
        "qps": {
            "mean": float(qps.mean()),
            "p99": float(np.percentile(qps, 99)),
            "guessed_fraction": float(guessed.sum() / qps.sum()) if qps.sum() else 0.0,
            "dual_fraction": float(dual.sum() / qps.sum()) if qps.sum() else 0.0,
        },
        "alloc_bytes_per_call": float(alloc_net),
        "alloc_peak_bytes": alloc_peak,
        "stages": stages,
        "stage_us": {
            k: {
                "median": float(np.median(times[v])),
                "p99": float(np.percentile(times[v], 99)),
                "python_overhead": float(np.median(overhead[v])),
                "proxsuite_iterations": float(np.median(iterations[v])),
            }
            for k, v in sorted(by_stage.items())
        },
    }


TABLE = ({"type": "plane", "name": "table", "normal": [0, 0, 1], "point": [0, 0, -0.1]},)


def all_cases() -> list[Case]:
    """Every case: the services' default mode, then the other modes as extra cases."""
    from services.safety.config import FilterSection

    paper = RobotModel()
    large_radii = {"fr3_link1": 0.09, **DEFAULT_LINK_RADII}
    large = RobotModel(spheres=fr3_link_spheres(large_radii))
    cases = [
        Case("paper", paper, 3, False),
        Case("paper_active", paper, 3, True),
        Case("large", large, 3 * len(_BODY), False, people=True),
        # The services' default geometry (12 capsules: Franka's coarse FR3 + hand model).
        Case("fr3_hand", RobotModel(geometry="fr3_hand"), 3, False),
        Case("fr3_hand_active", RobotModel(geometry="fr3_hand"), 3, True),
        # The same with a static plane 0.1 m below the base: what a cell's table costs (the
        # demo's table is at z = 0, where the base stands; this one the arm reaches below).
        Case("fr3_hand_table", RobotModel(geometry="fr3_hand"), 3, False, environment=TABLE),
    ]
    default = FilterSection().mode
    for base in [c for c in cases if c.name in ("paper_active", "fr3_hand_active", "large")]:
        for mode in MODES:
            if mode != default:
                cases.append(Case(base.name, base.model, base.obstacles_per_state, base.force_active,
                                  base.people, mode, base.environment))
    return cases


def select(cases: list[str] | None = None) -> list[Case]:
    """The cases named (a label ``name:mode``, or a bare name for its default-mode case)."""
    return [c for c in all_cases() if cases is None or c.label in cases or (c.name in cases and c.mode is None)]


def run(samples: int = 2000, seed: int = 0, cases: list[str] | None = None) -> dict:
    from hcbf.bench.machine import machine_info

    return {"machine": machine_info(), "cases": [run_case(c, samples, seed) for c in select(cases)]}
