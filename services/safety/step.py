"""One safety cycle on a robot: kinematics, joint box, barrier rows and the QP.

``SafetyStep`` is what the safety service, the in-process simulation and the benchmark call, so
all three exercise exactly the same code path.
"""

from __future__ import annotations

import numpy as np

from services.safety.barrier import SphereObstacles
from services.safety.filter import FilterConfig, FilterResult, HierarchicalCBFFilter
from shared.robot.model import Kinematics, RobotModel


class SafetyStep:
    """``qdot_safe = step(q, qdot_perf, obstacles)`` for a given robot model."""

    def __init__(self, model: RobotModel, config: FilterConfig | None = None, gamma_q: float = 10.0) -> None:
        self.model = model
        self.filter = HierarchicalCBFFilter(model.n, config)
        self.gamma_q = gamma_q

    @property
    def config(self) -> FilterConfig:
        return self.filter.config

    def __call__(
        self,
        q: np.ndarray,
        qdot_perf: np.ndarray,
        obstacles: SphereObstacles,
        kin: Kinematics | None = None,
    ) -> FilterResult:
        kin = self.model.compute(q) if kin is None else kin
        lo, hi = self.model.velocity_bounds(kin.q, self.gamma_q)
        return self.filter.solve(
            qdot_perf, kin.sphere_positions, kin.sphere_jacobians, kin.sphere_radii, obstacles, lo, hi
        )
