"""Configuration of the controller service (``python -m services.controller --print-config``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from services.controller.ik import PerformanceControllerConfig
from services.controller.trajectories import Trajectory, trajectory_from_config
from shared.config import BusConfig, ConfigError
from shared.config_fields import FieldError, bounded
from shared.robot import limits

#: The task of Table 1's "Circular X-Y" with the defaults of ``trajectories``.
DEFAULT_TRAJECTORY: dict[str, Any] = {"type": "circle_xy", "center": [0.45, 0.0, 0.45], "radius": 0.1, "period": 8.0}


@dataclass
class ControllerConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    #: qdot_perf messages per second (one controller cycle each).
    rate_hz: float = bounded(100.0, ge=1.0, le=1000.0, unit="Hz")
    #: The task: ``{type: circle_xy | circle_yz | square | pick_place | hold, ...fields}``
    #: (``services.controller.trajectories``). Without ``type`` the fields modify the default
    #: circle, so ``--set trajectory.radius=0.15`` works; a ``type`` starts from that type's
    #: own defaults.
    trajectory: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_TRAJECTORY))
    #: Eq. 5 task gain lambda (1/s), Eq. 6 damping mu, Eq. 7 null-space gain K_p (a number or
    #: one per joint); see ``PerformanceControllerConfig``.
    gain: float = PerformanceControllerConfig.gain
    damping: float = PerformanceControllerConfig.damping
    null_space_gain: float | list[float] = PerformanceControllerConfig.null_space_gain
    #: A RobotState older than this (since it arrived) is stale: no qdot_perf is published.
    state_timeout_s: float = bounded(0.1, gt=0.0, le=10.0, unit="s")

    def trajectory_config(self) -> dict[str, Any]:
        """The trajectory mapping with the default filled in where ``type`` is absent."""
        if not isinstance(self.trajectory, Mapping):
            raise ConfigError("trajectory", f"must be a mapping, got {self.trajectory!r}")
        if "type" in self.trajectory:
            return dict(self.trajectory)
        return {**DEFAULT_TRAJECTORY, **self.trajectory}

    def build_trajectory(self) -> Trajectory:
        try:
            return trajectory_from_config(self.trajectory_config())
        except ValueError as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError("trajectory", str(exc)) from None

    def performance_config(self) -> PerformanceControllerConfig:
        k = self.null_space_gain
        out = PerformanceControllerConfig(
            gain=self.gain, damping=self.damping, null_space_gain=tuple(k) if isinstance(k, list) else k
        )
        try:
            out.validate(limits.N_JOINTS)
        except FieldError as exc:  # the field it names, relative to this section
            raise ConfigError(exc.field, exc.message) from None
        return out

    def validate(self) -> None:
        self.build_trajectory()
        self.performance_config()
