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
from services.safety.environment import Environment
from services.safety.filter import MODES, FilterResult
from services.safety.separation import SeparationConfig, separate
from services.safety.step import SafetyStep
from shared.robot.geometry import CollisionModel, load_collision_model, reference_capsules
from shared.robot.kinematic import KinematicArm
from shared.robot.model import RobotModel
from services.scenario import Scenario

#: The old staleness rule, for comparisons only (``perception.margin: legacy``): no margin
#: below 0.1 s of age, then the approach speed times the whole age.
LEGACY_SOFT_S = 0.1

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
    obstacles: SphereObstacles  # the true obstacles (what the metrics measure)
    result: FilterResult
    margins: np.ndarray = field(default_factory=lambda: np.zeros(0))  # separation margin per obstacle
    #: The obstacles as the filter saw them (perceived: late, noisy, inflated by the margin);
    #: None = the true ones (ideal perception).
    seen: SphereObstacles | None = None
    #: Kinematics of the state after the step (``q``), for callbacks that need positions.
    kin: Any = None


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
        self.model = model or RobotModel(geometry=load_collision_model(scenario.geometry, scenario.tool))
        self.controller = PerformanceController(self.model, PerformanceControllerConfig(**scenario.controller))
        self.trajectory = trajectory_from_config(scenario.trajectory)
        self.safety = SafetyStep(
            self.model, scenario.filter_config(mode=method), environment=Environment.from_config(scenario.environment)
        )
        # The simulated perception chain: frames at rate_hz (0: every step), delivered latency_s
        # late, with Gaussian position noise; the filter sees the newest delivered frame,
        # extrapolated and inflated over its reaction time (services.safety.separation).
        perc = scenario.perception
        self.perception_rate = float(perc.get("rate_hz", 0.0))
        self.perception_latency = float(perc.get("latency_s", 0.0))
        self.perception_noise = float(perc.get("noise_m", 0.0))
        self.margin_policy = str(perc.get("margin", "reaction"))
        self.ideal_perception = self.perception_rate == 0 and self.perception_latency == 0 and self.perception_noise == 0
        self.separation = SeparationConfig()
        self._rng = np.random.default_rng(scenario.seed if scenario.seed is not None else 0)
        self._frames: list[tuple[float, np.ndarray, np.ndarray]] = []  # (stamp, positions, velocities)
        self._next_frame_t = 0.0
        self._seen_now: SphereObstacles | None = None
        self.last_margins = np.zeros(len(scenario.obstacles))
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

    def perceived(self, truth: SphereObstacles, t: float, dt: float) -> SphereObstacles:
        """What the filter sees at time ``t`` of the true obstacles (``truth``: the state at ``t + dt``).

        Ideal perception is the paper's set-up: the filter knows the obstacles' state at the end
        of the step. Otherwise the camera sees the state at ``t`` (the previous step's end) at
        ``rate_hz``; a frame reaches the filter ``latency_s`` after it was taken.
        """
        if self.ideal_perception or len(truth) == 0:
            return truth
        period = 1.0 / self.perception_rate if self.perception_rate > 0 else dt
        now = self._seen_now if self._seen_now is not None else truth  # the state at t
        self._seen_now = truth
        if t + 1e-12 >= self._next_frame_t:  # a camera frame of the true state now
            noise = self._rng.normal(0.0, self.perception_noise, now.positions.shape) if self.perception_noise else 0.0
            self._frames.append((t, now.positions + noise, now.velocities.copy()))
            self._next_frame_t = t + period
        delivered = [f for f in self._frames if f[0] + self.perception_latency <= t + 1e-12]
        if not delivered:  # the camera ran before the start: its first frame stands for then
            delivered = self._frames[:1]
        self._frames = [f for f in self._frames if f[0] >= delivered[-1][0]]  # drop what is superseded
        t_s, pos, vel = delivered[-1]
        reaction = (t + dt) - t_s  # age of the frame when this command has acted
        speeds = self.separation.speeds(truth.names)
        if self.margin_policy == "reaction":
            pos, radii, margins = separate(pos, vel, truth.radii, reaction, speeds)
        elif self.margin_policy == "legacy":
            margins = np.where(reaction > LEGACY_SOFT_S, speeds * reaction, 0.0)
            radii = truth.radii + margins
        else:
            radii, margins = truth.radii, np.zeros(len(truth))
        self.last_margins = margins
        return SphereObstacles(pos, vel, radii, truth.priorities, list(truth.names))

    def step(self) -> StepRecord:
        dt = self.scenario.dt
        t = self.t
        truth = self.obstacles_at(t + dt, dt)  # the obstacles' state at the end of this step
        obstacles = self.perceived(truth, t, dt)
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
            obstacles=truth,
            result=result,
            margins=self.last_margins.copy(),
            kin=self.kin,
            seen=obstacles,
        )


def surface_distances(kin, obstacles: SphereObstacles) -> np.ndarray:
    """Per obstacle: smallest surface distance to the robot's barrier geometry (m)."""
    if len(obstacles) == 0:
        return np.zeros(0)
    if kin.geometry is None:
        d = np.linalg.norm(kin.sphere_positions[None, :, :] - obstacles.positions[:, None, :], axis=2)
        return (d - kin.sphere_radii[None, :] - obstacles.radii[:, None]).min(axis=1)
    return kin.geometry.surface_distance(obstacles.positions, obstacles.radii).min(axis=1)


_REFERENCE_MODEL: RobotModel | None = None


def reference_model() -> RobotModel:
    """The FR3 with Franka's coarse capsules + hand (unmargined): the real robot's surface."""
    global _REFERENCE_MODEL
    if _REFERENCE_MODEL is None:
        _REFERENCE_MODEL = RobotModel(geometry=CollisionModel("reference", reference_capsules()))
    return _REFERENCE_MODEL


def run_simulation(
    scenario: Scenario,
    method: str = "hcbf",
    seed: int | None = None,
    duration: float | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    model: RobotModel | None = None,
) -> SimResult:
    """Run a scenario in-process and return the ``hcbf sim`` metrics."""
    if method not in MODES:
        raise ValueError(f"method must be one of {', '.join(MODES)}, got {method!r}")
    loop = ClosedLoop(scenario, method, model)
    duration = scenario.duration if duration is None else float(duration)
    steps = int(round(duration / scenario.dt))
    k = len(scenario.obstacles)
    eps = loop.safety.config.epsilon
    d_min = np.full(k, np.inf)
    d_ref = np.full(k, np.inf)  # to Franka's coarse model of the real robot (+ hand)
    h_min = np.full(k, np.inf)
    margin_max = np.zeros(k)
    fr3 = loop.model.n == 7 and loop.model.model.name == "fr3"
    ref = reference_model() if fr3 else None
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
            margin_max = np.maximum(margin_max, loop.last_margins)
            if ref is not None:
                d_ref = np.minimum(d_ref, surface_distances(ref.compute(loop.arm.q), rec.obstacles))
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
                "d_min_reference": float(d_ref[j]),
                "h_min": float(h_min[j]),
                "margin_max": float(margin_max[j]),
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
        extra={"geometry": loop.model.geometry.name, "perception": dict(scenario.perception)},
    )
