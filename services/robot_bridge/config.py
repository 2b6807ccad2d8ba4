"""Configuration of the robot bridge (``python -m services.robot_bridge --print-config``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.robot_bridge.backends import BACKENDS
from shared.config import BusConfig, ConfigError
from shared.robot import limits

#: Start configuration of the simulated arm: elbow up, flange about 0.47 m in front of the
#: base at 0.52 m height, well inside every joint limit.
DEFAULT_Q0: tuple[float, ...] = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)

#: The FR3 runs its joint-velocity interface at exactly 1 kHz.
FR3_CONTROL_HZ = 1000.0


@dataclass
class RobotBridgeConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    #: Which arm to drive: a name of ``services.robot_bridge.backends.BACKENDS``.
    backend: str = "sim"
    #: Start configuration of the simulated arm (rad); a real robot starts where it stands.
    q0: list[float] = field(default_factory=lambda: list(DEFAULT_Q0))
    #: Control rate: one watchdog/limiter step and one backend command per period, and the
    #: simulated arm's integration rate. The FR3 needs 1000.
    control_hz: float = 1000.0
    #: RobotState publish rate; ``control_hz / state_hz`` must be a whole number.
    state_hz: float = 250.0
    #: A qdot_safe older than this (since it arrived) is stale: the arm ramps down to rest.
    watchdog_s: float = 0.05
    #: A qdot_safe whose source timestamp is already older than this when it arrives is
    #: rejected (e.g. commands queued during a short link outage and delivered late). Coarse
    #: on purpose: it must tolerate the clock offset between the safety and robot hosts
    #: (keep them NTP/PTP-synchronised); 0 disables the check.
    max_command_delay_s: float = 0.25
    #: Refuse to start when another robot_bridge of the same cell is alive: two bridges would
    #: both drive one arm (e.g. a compose profile enabled without scaling the default one).
    exclusive: bool = True

    @property
    def rate_hz(self) -> float:
        """The service loop rate (``Service`` base class): the control rate."""
        return self.control_hz

    @property
    def state_every(self) -> int:
        """Control periods per published RobotState."""
        return int(round(self.control_hz / self.state_hz))

    def validate(self) -> None:
        if self.backend not in BACKENDS:
            choices = ", ".join(repr(k) for k in sorted(BACKENDS))
            raise ConfigError("backend", f"unknown robot backend {self.backend!r}; choose one of {choices}")
        q0 = np.asarray(self.q0, dtype=float)
        if q0.shape != (limits.N_JOINTS,) or not np.all(np.isfinite(q0)):
            raise ConfigError("q0", f"must be {limits.N_JOINTS} finite joint angles (rad), got {self.q0!r}")
        outside = [i + 1 for i in range(limits.N_JOINTS) if not limits.Q_MIN[i] <= q0[i] <= limits.Q_MAX[i]]
        if outside:
            ranges = ", ".join(f"J{i} [{limits.Q_MIN[i - 1]}, {limits.Q_MAX[i - 1]}]" for i in outside)
            raise ConfigError("q0", f"outside the FR3 joint limits: {ranges}, got {self.q0!r}")
        if not (math.isfinite(self.control_hz) and 10.0 <= self.control_hz <= 5000.0):
            raise ConfigError("control_hz", f"must be in [10, 5000] Hz, got {self.control_hz}")
        if self.backend == "fr3" and self.control_hz != FR3_CONTROL_HZ:
            raise ConfigError("control_hz", f"the FR3 backend runs at {FR3_CONTROL_HZ:g} Hz, got {self.control_hz}")
        if not (math.isfinite(self.state_hz) and 0.0 < self.state_hz <= self.control_hz):
            raise ConfigError("state_hz", f"must be in (0, control_hz = {self.control_hz:g}] Hz, got {self.state_hz}")
        ratio = self.control_hz / self.state_hz
        if abs(ratio - round(ratio)) > 1e-6 * ratio:
            raise ConfigError(
                "state_hz",
                f"control_hz / state_hz must be a whole number (a state every k control periods), "
                f"got {self.control_hz:g} / {self.state_hz:g} = {ratio:.4g}",
            )
        if not (math.isfinite(self.max_command_delay_s) and 0.0 <= self.max_command_delay_s <= 10.0):
            raise ConfigError("max_command_delay_s", f"must be in [0, 10] s, got {self.max_command_delay_s}")
        period = 1.0 / self.control_hz
        if not (math.isfinite(self.watchdog_s) and 2 * period <= self.watchdog_s <= 1.0):
            raise ConfigError(
                "watchdog_s", f"must be in [2 control periods = {2 * period:g}, 1] s, got {self.watchdog_s}"
            )
