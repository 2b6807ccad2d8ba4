"""Configuration of the safety service (defaults: the paper's Section 4.1 values)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from services.safety.environment import Environment
from services.safety.filter import FilterConfig
from services.safety.params import filter_config
from services.safety.separation import SeparationConfig
from services.safety.staleness import StalenessConfig
from shared.config import BusConfig
from shared.robot.geometry import DEFAULT_GEOMETRY, load_collision_model


@dataclass
class FilterSection:
    """The filter parameters as they appear in a config file (levels as keys)."""

    mode: Literal["hcbf", "cbf"] = "hcbf"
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

    def to_filter_config(self) -> FilterConfig:
        """Through the one builder shared with the simulation and the experiments."""
        return filter_config(dataclasses.asdict(self), where="filter")

    def validate(self) -> None:
        self.to_filter_config()


@dataclass
class SafetyServiceConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    #: Filter cycles per second (each publishes one qdot_safe).
    rate_hz: float = 250.0
    #: SafetyStatus messages per second.
    status_hz: float = 20.0
    filter: FilterSection = field(default_factory=FilterSection)
    staleness: StalenessConfig = field(default_factory=StalenessConfig)
    #: The joint box is intersected with the velocities reachable from the measured ``dq``
    #: within this horizon at the acceleration limit (``dq +- a_max * horizon``; 0 disables).
    #: One 4 ms cycle would make every fast approach look infeasible; 50 ms keeps the plan
    #: within what the bridge's rate limiter will actually deliver soon.
    accel_horizon_s: float = 0.05
    separation: SeparationConfig = field(default_factory=SeparationConfig)
    #: Barrier geometry: a preset (fr3_hand, fr3_flange, paper) or a collision-model YAML file
    #: (docs/geometry.md), plus tool primitives in the flange frame (a gripper, a held part).
    geometry: str = DEFAULT_GEOMETRY
    tool: list = field(default_factory=list)
    #: Static workspace obstacles (planes, boxes): never relaxed (services/safety/environment.py).
    environment: list = field(default_factory=list)

    def validate(self) -> None:
        if not 1.0 <= self.rate_hz <= 2000.0:
            raise ValueError(f"rate_hz must be in [1, 2000], got {self.rate_hz}")
        if not 0.0 < self.status_hz <= self.rate_hz:
            raise ValueError(f"status_hz must be in (0, rate_hz], got {self.status_hz}")
        if not 0.0 <= self.accel_horizon_s <= 1.0:
            raise ValueError(f"accel_horizon_s must be in [0, 1], got {self.accel_horizon_s}")
        load_collision_model(self.geometry, self.tool)  # names the file, entry and reason
        Environment.from_config(self.environment, "environment")
        self.separation.validate()
