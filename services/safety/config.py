"""Configuration of the safety service (defaults: the paper's Section 4.1 values)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from services.safety.environment import Environment
from services.safety.filter import DEFAULT_MODE, FilterConfig
from services.safety.params import filter_config
from services.safety.separation import SeparationConfig
from services.safety.staleness import StalenessConfig
from shared.config import BusConfig
from shared.config_fields import bounded
from shared.robot.geometry import DEFAULT_GEOMETRY, load_collision_model


@dataclass
class FilterSection:
    """The filter parameters as they appear in a config file (levels as keys)."""

    #: The lexicographic hierarchy (docs/results.md, "The services' default mode": over Table 3's
    #: 300 paired runs it misses an issue-12 target in 6 runs, the paper's weighted hcbf in 229,
    #: the plain CBF in 40; its cost is extra bounded QPs only in cycles where Eq. 14 is infeasible).
    mode: Literal["hcbf", "cbf", "lexicographic"] = DEFAULT_MODE
    gamma: float = 1.0
    gamma_levels: dict = field(default_factory=dict)  # {level: gamma}, overrides ``gamma``
    #: Section 4.1 (blue 500, green 250), extended for the default body model's level 3 (hands).
    beta: dict = field(default_factory=lambda: {1: 500.0, 2: 250.0, 3: 125.0})
    beta_default: float = 100.0
    delta_max: dict = field(default_factory=dict)
    performance_weight: float = 200.0
    epsilon: float = 0.02
    max_iter: int = 25
    max_iter_in: int = 20
    environment_gamma: float = 1.0
    #: Acceleration-aware (braking-distance) barrier per level; on for level 0 (the strict level)
    #: by default: it keeps a fast hand off the robot where the velocity-level barrier does not
    #: (docs/results.md, "A fast hand"); {} switches it off.
    acceleration_aware: dict = field(default_factory=lambda: {0: True})
    braking_fraction: float = 0.5

    def to_filter_config(self) -> FilterConfig:
        """Through the one builder shared with the simulation and the experiments."""
        return filter_config(dataclasses.asdict(self), where="filter")

    def validate(self) -> None:
        self.to_filter_config()


@dataclass
class SafetyServiceConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    #: Filter cycles per second (each publishes one qdot_safe).
    rate_hz: float = bounded(250.0, ge=1.0, le=2000.0, unit="Hz")
    #: SafetyStatus messages per second.
    status_hz: float = bounded(20.0, gt=0.0, unit="Hz")
    filter: FilterSection = field(default_factory=FilterSection)
    staleness: StalenessConfig = field(default_factory=StalenessConfig)
    #: The joint box is intersected with the velocities the bridge's jerk-limited shaping stage
    #: can reach from the measured ``dq`` and settle at within this horizon
    #: (``dq +- settle_reach(horizon, shaping_max_acceleration, shaping_max_jerk)``,
    #: ``shared.robot.braking``). ``None``: one safety period (``1 / rate_hz``), the exact
    #: one-cycle reach; 0 disables. Default 50 ms: the filter re-plans every period and the
    #: stage moves monotonically towards the planned velocity, so a plan 50 ms ahead is executed
    #: in part, in the right direction. Measured on ``hard`` seed 0 in the stack (paper set-up,
    #: loaded 2-core machine): one period made the strict level infeasible so often that red
    #: ended at -0.107 m; 50 ms gave -0.036..+0.028 m over 3 runs. Revisit with an acceleration-
    #: aware barrier (issue 12).
    accel_horizon_s: float | None = bounded(0.05, ge=0.0, le=1.0, unit="s", note="(or null: one safety period)")
    #: Body-part sequence numbers that stop advancing mean a second publisher on body_parts:
    #: controlled stop until none was seen for this long (s).
    second_publisher_hold_s: float = bounded(1.0, ge=0.0, le=60.0, unit="s")
    #: The bridge's shaping limits (``robot_bridge`` ``max_acceleration`` / ``max_jerk``).
    shaping_max_acceleration: float = bounded(9.9, gt=0.0, le=10.0, unit="rad/s^2")
    shaping_max_jerk: float = bounded(4950.0, gt=0.0, le=5000.0, unit="rad/s^3")
    separation: SeparationConfig = field(default_factory=SeparationConfig)
    #: Barrier geometry: a preset (fr3_hand, fr3_flange, paper) or a collision-model YAML file
    #: (docs/geometry.md), plus tool primitives in the flange frame (a gripper, a held part).
    geometry: str = DEFAULT_GEOMETRY
    tool: list = field(default_factory=list)
    #: Static workspace obstacles (planes, boxes): never relaxed (services/safety/environment.py).
    environment: list = field(default_factory=list)

    def validate(self) -> None:
        if self.status_hz > self.rate_hz:
            raise ValueError(f"status_hz must be <= rate_hz = {self.rate_hz:g}, got {self.status_hz}")
        load_collision_model(self.geometry, self.tool)  # names the file, entry and reason
        Environment.from_config(self.environment, "environment")

    @property
    def accel_window_s(self) -> float:
        """The horizon the acceleration window uses (s; 0 = no window)."""
        return 1.0 / self.rate_hz if self.accel_horizon_s is None else float(self.accel_horizon_s)
