"""One safety cycle on a robot: kinematics, joint box, barrier rows and the QP.

``SafetyStep`` is what the safety service, the in-process simulation and the benchmark call, so
all three exercise exactly the same code path.

The joint box is the robot's position-dependent velocity box (``RobotModel.velocity_bounds``)
and, when the current joint velocity ``dq`` and the command period ``dt`` are given, the window
reachable within the acceleration limit, ``dq +- a_max dt``. With that window the filter plans
with the velocity the robot will really take, so the bridge's rate limiter never silently
undoes a CBF correction. The same ``dq`` (at rest when not given) and the model's ``a_max`` and
``v_max`` feed
the filter's acceleration-aware barrier where it is on (``services.safety.filter``).

Where it can, a call runs its first pass (kinematics, box, rows, the fast check) as one compiled
call (``services.safety.fused``) that gives the separate calls' numbers bit for bit.
"""

from __future__ import annotations

import numpy as np

from services.safety.barrier import SphereObstacles, _finite_array
from services.safety.environment import Environment
from services.safety.filter import FilterConfig, FilterResult, HierarchicalCBFFilter
from services.safety.fused import FusedRows
from shared.robot.kernels import owned
from shared.robot.model import Kinematics, RobotModel


def acceleration_window(
    lo: np.ndarray, hi: np.ndarray, dq: np.ndarray, a_max: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Intersect the box with ``[dq - a_max dt, dq + a_max dt]``, never leaving it empty.

    If the window lies entirely outside the box (e.g. braking near a joint limit takes longer
    than one period) the result is the window's point closest to the box.
    """
    wlo, whi = dq - a_max * dt, dq + a_max * dt
    new_lo, new_hi = np.maximum(lo, wlo), np.minimum(hi, whi)
    below, above = whi < lo, wlo > hi
    new_lo = np.where(below, whi, np.where(above, wlo, new_lo))
    new_hi = np.where(below, whi, np.where(above, wlo, new_hi))
    return new_lo, new_hi


class SafetyStep:
    """``qdot_safe = step(q, qdot_perf, obstacles)`` for a given robot model."""

    def __init__(
        self,
        model: RobotModel,
        config: FilterConfig | None = None,
        gamma_q: float = 10.0,
        environment: Environment | None = None,
    ) -> None:
        self.model = model
        self.filter = HierarchicalCBFFilter(model.n, config)
        self.gamma_q = gamma_q
        #: Static workspace obstacles (never relaxed); empty by default.
        self.environment = environment or Environment()
        #: The first pass in one compiled call (``services.safety.fused``), if it agrees with the
        #: separate calls on probe states; None: the separate calls only.
        fused = FusedRows(model, self.filter)
        self.fused: FusedRows | None = fused if fused.agrees(gamma_q) else None

    @property
    def config(self) -> FilterConfig:
        return self.filter.config

    def bounds(self, q: np.ndarray, dq: np.ndarray | None = None, dt: float | None = None):
        lo, hi = self.model.velocity_bounds(q, self.gamma_q)
        if dq is not None and dt is not None:
            # Checked here, so a bad dq is named as such (not as the box it would make).
            dq = _finite_array("dq", dq, (self.model.n,))
            lo, hi = acceleration_window(lo, hi, dq, self.model.a_max, dt)
        return lo, hi

    def cycle_rows(self, geometry, obstacles: SphereObstacles, dq: np.ndarray | None = None):
        """The body rows and their levels exactly as ``__call__`` hands them to the filter (the
        robot's acceleration and speed limits feed the acceleration-aware barrier): for audits."""
        return self.filter.cycle_rows(geometry, obstacles, dq, self.model.a_max, v_max=self.model.v_max)

    def __call__(
        self,
        q: np.ndarray,
        qdot_perf: np.ndarray,
        obstacles: SphereObstacles,
        kin: Kinematics | None = None,
        dq: np.ndarray | None = None,
        dt: float | None = None,
    ) -> FilterResult:
        result = None
        # A read-only or strided q, qdot_perf or dq is copied, not compiled for (``kernels.owned``).
        q, qdot_perf = owned(q), owned(qdot_perf)
        dq = None if dq is None else owned(dq)
        if kin is None and self.fused is not None:
            result = self.fused(q, qdot_perf, obstacles, dq, dt, self.gamma_q, self.environment)
        if result is None:
            kin = self.model.compute(q) if kin is None else kin
            lo, hi = self.bounds(kin.q, dq, dt)
            env = None
            if len(self.environment):
                cfg = self.filter.config
                env = self.environment.rows(kin.geometry, cfg.environment_gamma, cfg.epsilon)
            result = self.filter.solve_geometry(qdot_perf, kin.geometry, obstacles, lo, hi, env,
                                                dq=dq, a_max=self.model.a_max, v_max=self.model.v_max)
        if result.environment_h:
            names = self.environment.names
            result.environment_h = {names[i]: v for i, v in result.environment_h.items()}
        return result
