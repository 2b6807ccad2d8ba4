"""Configuration of the robot bridge (``python -m services.robot_bridge --print-config``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.robot_bridge.backends import BACKENDS
from services.robot_bridge.backends.vendor import CollisionBehavior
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
    #: Which arm to drive: ``sim`` | ``franky`` | ``pylibfranka``.
    backend: str = "sim"
    #: FR3 control box address (FCI), for ``franky`` and ``pylibfranka``.
    robot_ip: str = ""
    #: libfranka real-time scheduling: ``enforce`` (needs an RT kernel) or ``ignore``.
    realtime: str = "enforce"
    #: The FR3's contact thresholds (a contact above them is a reflex: mode fault).
    collision: CollisionBehavior = field(default_factory=CollisionBehavior)
    #: franky's global relative dynamics factor; franky's own Ruckig must be no looser than
    #: the shaping limits: ``factor <= min(max_acceleration / 10, max_jerk / 5000)``.
    relative_dynamics_factor: float = 0.99
    #: franky holds each target this long if no update follows, then brakes by itself.
    franky_hold_ms: int = 50
    #: Drive the franky/pylibfranka code path against the fake FCI (a dry run, no robot).
    fake_robot: bool = False
    #: sim backend only: a written command above the velocity limit or jumping more than
    #: ``a_max * period`` (libfranka's discontinuity checks, per 1 kHz sample) is a robot fault
    #: (mode fault, the reason published) instead of only counted. ``hcbf chaos`` sets it.
    sim_strict: bool = False
    #: Shaping limits (one place for every backend): at most the FR3's 10 rad/s^2 and
    #: 5000 rad/s^3, and below libfranka's checks at 10 - 1e-3 / 5000 - 1e-3.
    max_acceleration: float = 9.9
    max_jerk: float = 4950.0
    #: Fraction of the FR3 joint speed limits the shaped stream may use, in (0, 1].
    velocity_scale: float = 1.0
    #: A qdot_safe whose ``state_stamp_ns`` (the RobotState it was computed from, stamped by
    #: this bridge's clock) is older than this when the command is applied is not used: the
    #: arm brakes. Independent of clock offsets between hosts.
    max_state_age_s: float = 0.05
    #: Accept qdot_safe only while exactly one safety liveliness token is alive.
    require_safety_token: bool = True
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
        real = self.backend in ("franky", "pylibfranka")
        if real and self.control_hz != FR3_CONTROL_HZ:
            raise ConfigError(
                "control_hz", f"the {self.backend} backend runs at the FR3's {FR3_CONTROL_HZ:g} Hz, got {self.control_hz}; set control_hz: 1000"
            )
        if real and not self.fake_robot and not self.robot_ip.strip():
            raise ConfigError("robot_ip", f"backend {self.backend!r} needs the FR3's address: set robot_ip (e.g. 172.16.0.2)")
        if self.realtime not in ("enforce", "ignore"):
            raise ConfigError("realtime", f"must be 'enforce' or 'ignore', got {self.realtime!r}")
        try:
            self.collision.validate("collision")
        except ValueError as exc:
            raise ConfigError("collision", str(exc)) from None
        a_fr3, j_fr3 = float(limits.A_MAX.min()), float(limits.J_MAX.min())
        if not (math.isfinite(self.max_acceleration) and 0 < self.max_acceleration <= a_fr3):
            raise ConfigError(
                "max_acceleration", f"must be in (0, {a_fr3:g}] rad/s^2 (the FR3's limit; lower is allowed, higher never), got {self.max_acceleration}"
            )
        if not (math.isfinite(self.max_jerk) and 0 < self.max_jerk <= j_fr3):
            raise ConfigError(
                "max_jerk", f"must be in (0, {j_fr3:g}] rad/s^3 (the FR3's limit; lower is allowed, higher never), got {self.max_jerk}"
            )
        if not (math.isfinite(self.velocity_scale) and 0 < self.velocity_scale <= 1):
            raise ConfigError("velocity_scale", f"must be in (0, 1] (a fraction of the FR3's joint speed limits), got {self.velocity_scale}")
        f_max = min(self.max_acceleration / a_fr3, self.max_jerk / j_fr3)
        if not (math.isfinite(self.relative_dynamics_factor) and 0 < self.relative_dynamics_factor <= f_max + 1e-12):
            raise ConfigError(
                "relative_dynamics_factor",
                f"must be in (0, {f_max:.4g}] so franky's Ruckig is no looser than max_acceleration/max_jerk, got {self.relative_dynamics_factor}",
            )
        if not (isinstance(self.franky_hold_ms, int) and 2 <= self.franky_hold_ms <= 1000):
            raise ConfigError("franky_hold_ms", f"must be a whole number of ms in [2, 1000], got {self.franky_hold_ms!r}")
        if not (math.isfinite(self.max_state_age_s) and 0.002 <= self.max_state_age_s <= 1.0):
            raise ConfigError("max_state_age_s", f"must be in [0.002, 1] s, got {self.max_state_age_s}")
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
