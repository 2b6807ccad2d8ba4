"""Benchmark of the whole safety step: kinematics, Jacobians, rows, joint box and the QP.

Cases (random states from a fixed seed, each timed call being one full ``SafetyStep``):

* ``paper``: the FR3 with the paper's 6 link spheres and 3 obstacles (18 CBF rows + box), the
  obstacles placed at random within reach of the robot, so some cycles need the QP and some
  take the fast path (no row violated by the clipped performance command).
* ``paper_active``: the same, but every state has a row violated by the performance command,
  so every call solves the QP: the cost when someone is in the way.
* ``large``: 3 people x 20 body spheres against 7 link spheres (420 CBF rows + box).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from services.safety.barrier import SphereObstacles
from services.safety.step import SafetyStep
from shared.robot.model import DEFAULT_LINK_RADII, RobotModel, fr3_link_spheres


@dataclass
class Case:
    name: str
    model: RobotModel
    obstacles_per_state: int
    force_active: bool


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


def run_case(case: Case, samples: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    step = SafetyStep(case.model)
    states = []
    while len(states) < samples:
        q, kin, qdot_perf, obstacles = _random_state(rng, case.model, case.obstacles_per_state)
        if case.force_active:
            # Push the performance command into the closest obstacle so the QP must act.
            r = step(q, qdot_perf, obstacles, kin=kin)
            if r.stage == "fast":
                continue
        states.append((q, qdot_perf, obstacles))
    for q, qdot_perf, obstacles in states[: min(50, samples)]:  # warm-up: allocate QP objects
        step(q, qdot_perf, obstacles)
    times = np.empty(samples)
    stages: dict[str, int] = {}
    for i, (q, qdot_perf, obstacles) in enumerate(states):
        t0 = time.perf_counter_ns()
        result = step(q, qdot_perf, obstacles)
        times[i] = (time.perf_counter_ns() - t0) / 1e3
        stages[result.stage] = stages.get(result.stage, 0) + 1
    m = len(case.model.spheres)
    return {
        "name": case.name,
        "constraints": m * case.obstacles_per_state,
        "box": case.model.n,
        "n": case.model.n,
        "samples": samples,
        "median_us": float(np.median(times)),
        "p99_us": float(np.percentile(times, 99)),
        "max_us": float(times.max()),
        "stages": stages,
    }


def run(samples: int = 2000, seed: int = 0, cases: list[str] | None = None) -> dict:
    from hcbf.bench.machine import machine_info

    paper = RobotModel()
    large_radii = {"fr3_link1": 0.09, **DEFAULT_LINK_RADII}
    large = RobotModel(spheres=fr3_link_spheres(large_radii))
    all_cases = [
        Case("paper", paper, 3, False),
        Case("paper_active", paper, 3, True),
        Case("large", large, 60, False),
    ]
    selected = [c for c in all_cases if cases is None or c.name in cases]
    return {"machine": machine_info(), "cases": [run_case(c, samples, seed) for c in selected]}
