"""In-process closed loop: trajectory -> performance controller -> safety filter -> kinematic FR3.

The same objects the services wrap (``PerformanceController``, ``SafetyStep``, ``RobotModel``,
``KinematicArm``, the obstacle motion models) run here in one process, step by step, with no
transport. Each step of length ``dt``:

1. the obstacles move (the spring-damper of Eq. 17 chases the current end effector);
2. the controller computes ``qdot_perf`` for the trajectory reference at time t (Eq. 5);
3. the filter turns it into ``qdot_safe`` for the current robot state and obstacles (Eq. 15);
4. the arm applies ``qdot_safe`` under its velocity/acceleration limits for ``dt``.

Metrics are taken on the state after each step: end-effector tracking error, surface distance
and barrier value per obstacle (the smallest over the robot spheres), the filter status and
relaxation per level, and the filter's wall time.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.controller.ik import PerformanceController, PerformanceControllerConfig
from services.controller.trajectories import trajectory_from_config
from services.safety.barrier import SphereObstacles
from services.safety.filter import FilterResult
from services.safety.step import SafetyStep
from shared.robot.kinematic import KinematicArm
from shared.robot.model import RobotModel
from shared.scenario import Scenario

#: An obstacle counts as violated when its barrier value goes below this (m).
VIOLATION_TOLERANCE = 1e-3


@dataclass
class StepRecord:
    """What one step produced; handed to ``on_step`` callbacks (plots, recordings)."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    ee: np.ndarray
    p_des: np.ndarray
    qdot_perf: np.ndarray
    qdot_safe: np.ndarray
    obstacles: SphereObstacles
    result: FilterResult


@dataclass
class SimResult:
    scenario: str
    method: str
    seed: int
    steps: int
    dt: float
    rmse: float
    obstacles: list[dict[str, Any]]
    delta_max: dict[str, float]
    status_counts: dict[str, int]
    solve_us: dict[str, float]
    limit_hits: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        out.update(out.pop("extra"))
        return out


class ClosedLoop:
    """The wiring of one in-process run; ``step()`` advances by one ``dt``."""

    def __init__(self, scenario: Scenario, method: str = "hcbf", model: RobotModel | None = None) -> None:
        self.scenario = scenario
        self.method = method
        self.model = model or RobotModel()
        self.controller = PerformanceController(self.model, PerformanceControllerConfig(**scenario.controller))
        self.trajectory = trajectory_from_config(scenario.trajectory)
        self.safety = SafetyStep(self.model, scenario.filter_config(mode=method))
        self.arm = KinematicArm.for_model(self.model, scenario.q0)
        self.motions = scenario.make_motions()
        self.names = [o.name for o in scenario.obstacles]
        self.radii = np.array([o.radius for o in scenario.obstacles], dtype=float)
        self.priorities = np.array([o.priority for o in scenario.obstacles], dtype=int)
        self.t = 0.0
        self.kin = self.model.compute(self.arm.q)

    def obstacles_at(self, t: float, dt: float) -> SphereObstacles:
        states = [m.step(t, dt, self.kin.ee_position) for m in self.motions]
        if not states:
            return SphereObstacles.empty()
        return SphereObstacles(
            np.array([s[0] for s in states]),
            np.array([s[1] for s in states]),
            self.radii,
            self.priorities,
            list(self.names),
        )

    def step(self) -> StepRecord:
        dt = self.scenario.dt
        t = self.t
        obstacles = self.obstacles_at(t + dt, dt)  # the obstacles' state at the end of this step
        p_des, pdot_des = self.trajectory.sample(t)
        qdot_perf = self.controller.qdot_perf(self.arm.q, p_des, pdot_des, kin=self.kin)
        result = self.safety(self.arm.q, qdot_perf, obstacles, kin=self.kin, dq=self.arm.dq, dt=dt)
        self.arm.step(result.qdot, dt)
        self.t = t + dt
        self.kin = self.model.compute(self.arm.q)
        return StepRecord(
            t=self.t,
            q=self.arm.q.copy(),
            dq=self.arm.dq.copy(),
            ee=self.kin.ee_position.copy(),
            p_des=np.asarray(p_des, dtype=float),
            qdot_perf=qdot_perf,
            qdot_safe=result.qdot,
            obstacles=obstacles,
            result=result,
        )


def surface_distances(kin, obstacles: SphereObstacles) -> np.ndarray:
    """Per obstacle: smallest centre distance minus both radii over the robot spheres (m)."""
    if len(obstacles) == 0:
        return np.zeros(0)
    d = np.linalg.norm(kin.sphere_positions[None, :, :] - obstacles.positions[:, None, :], axis=2)
    return (d - kin.sphere_radii[None, :] - obstacles.radii[:, None]).min(axis=1)


def run_simulation(
    scenario: Scenario,
    method: str = "hcbf",
    seed: int | None = None,
    duration: float | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    model: RobotModel | None = None,
) -> SimResult:
    """Run a scenario in-process and return the ``hcbf sim`` metrics."""
    if method not in ("hcbf", "cbf"):
        raise ValueError(f"method must be 'hcbf' or 'cbf', got {method!r}")
    loop = ClosedLoop(scenario, method, model)
    duration = scenario.duration if duration is None else float(duration)
    steps = int(round(duration / scenario.dt))
    k = len(scenario.obstacles)
    eps = loop.safety.config.epsilon
    d_min = np.full(k, np.inf)
    h_min = np.full(k, np.inf)
    sq_err = 0.0
    levels = sorted(set(int(p) for p in loop.priorities))
    delta_max = {lv: 0.0 for lv in levels if lv > 0}
    status = Counter()
    solve_us = np.empty(steps)
    for i in range(steps):
        rec = loop.step()
        err = rec.ee - rec.p_des
        sq_err += float(err @ err)
        # Distances against where the obstacles are now (after both moved).
        if k:
            d = surface_distances(loop.kin, rec.obstacles)
            d_min = np.minimum(d_min, d)
            h_min = np.minimum(h_min, d - eps)
        status[rec.result.status] += 1
        for lv, value in rec.result.deltas.items():
            if lv > 0:
                delta_max[lv] = max(delta_max[lv], value)
        solve_us[i] = rec.result.solve_us
        if on_step is not None:
            on_step(rec)
    return SimResult(
        scenario=scenario.name,
        method=method,
        seed=int(scenario.seed if seed is None else seed) if (seed is not None or scenario.seed is not None) else 0,
        steps=steps,
        dt=scenario.dt,
        rmse=float(np.sqrt(sq_err / max(steps, 1))),
        obstacles=[
            {
                "name": o.name,
                "priority": o.priority,
                "radius": o.radius,
                "d_min": float(d_min[j]),
                "h_min": float(h_min[j]),
                "violated": bool(h_min[j] < -VIOLATION_TOLERANCE),
            }
            for j, o in enumerate(scenario.obstacles)
        ],
        delta_max={str(lv): float(v) for lv, v in delta_max.items()},
        status_counts=dict(status),
        solve_us={
            "median": float(np.median(solve_us)) if steps else 0.0,
            "p99": float(np.percentile(solve_us, 99)) if steps else 0.0,
        },
        limit_hits=loop.arm.limit_hits,
    )
