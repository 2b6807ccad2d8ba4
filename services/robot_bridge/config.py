"""Configuration of the robot bridge (``python -m services.robot_bridge --print-config``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.robot_bridge.backends import BACKENDS
from services.robot_bridge.backends.vendor import CollisionBehavior
from shared.config import BusConfig, ConfigError
from shared.config_fields import bounded
from shared.robot import limits

#: Start configuration of the simulated arm: elbow up, flange about 0.47 m in front of the
#: base at 0.52 m height, well inside every joint limit.
DEFAULT_Q0: tuple[float, ...] = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)

#: The FR3 runs its joint-velocity interface at exactly 1 kHz.
FR3_CONTROL_HZ = 1000.0
#: The FR3's joint acceleration and jerk limits (the smallest over the joints).
A_FR3, J_FR3 = float(limits.A_MAX.min()), float(limits.J_MAX.min())
_FR3_LIMIT = "(the FR3's limit; lower is allowed, higher never)"


@dataclass
class RobotBridgeConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    #: Which arm to drive: ``sim`` | ``franky`` | ``pylibfranka``.
    backend: str = "sim"
    #: FR3 control box address (FCI), for ``franky`` and ``pylibfranka``.
    robot_ip: str = ""
    #: libfranka real-time scheduling: ``enforce`` (needs an RT kernel) or ``ignore``.
    realtime: str = bounded("enforce", choices=("enforce", "ignore"))
    #: The FR3's contact thresholds (a contact above them is a reflex: mode fault).
    collision: CollisionBehavior = field(default_factory=CollisionBehavior)
    #: franky's global relative dynamics factor; franky's own Ruckig must be no looser than
    #: the shaping limits: ``factor <= min(max_acceleration / 10, max_jerk / 5000)``.
    relative_dynamics_factor: float = 0.99
    #: franky holds each target this long if no update follows, then brakes by itself.
    franky_hold_ms: int = bounded(50, ge=2, le=1000, unit="ms")
    #: Drive the franky/pylibfranka code path against the fake FCI (a dry run, no robot).
    fake_robot: bool = False
    #: sim backend only: a written command above the velocity limit or jumping more than
    #: ``a_max * period`` (libfranka's discontinuity checks, per 1 kHz sample) is a robot fault
    #: (mode fault, the reason published) instead of only counted. ``hcbf chaos`` sets it.
    sim_strict: bool = False
    #: Shaping limits (one place for every backend): at most the FR3's 10 rad/s^2 and
    #: 5000 rad/s^3, and below libfranka's checks at 10 - 1e-3 / 5000 - 1e-3.
    max_acceleration: float = bounded(9.9, gt=0.0, le=A_FR3, unit="rad/s^2", note=_FR3_LIMIT)
    max_jerk: float = bounded(4950.0, gt=0.0, le=J_FR3, unit="rad/s^3", note=_FR3_LIMIT)
    #: Fraction of the FR3 joint speed limits the shaped stream may use, in (0, 1].
    velocity_scale: float = bounded(1.0, gt=0.0, le=1.0, note="(a fraction of the FR3's joint speed limits)")
    #: A qdot_safe whose ``state_stamp_ns`` (the RobotState it was computed from, stamped by
    #: this bridge's clock) is older than this when the command is applied is not used: the
    #: arm brakes. Independent of clock offsets between hosts.
    max_state_age_s: float = bounded(0.05, ge=0.002, le=1.0, unit="s")
    #: Accept qdot_safe only while exactly one safety liveliness token is alive.
    require_safety_token: bool = True
    #: Start configuration of the simulated arm (rad); a real robot starts where it stands.
    q0: list[float] = field(default_factory=lambda: list(DEFAULT_Q0))
    #: Control rate: one watchdog/limiter step and one backend command per period, and the
    #: simulated arm's integration rate. The FR3 needs 1000.
    control_hz: float = bounded(1000.0, ge=10.0, le=5000.0, unit="Hz")
    #: RobotState publish rate; ``control_hz / state_hz`` must be a whole number.
    state_hz: float = bounded(250.0, gt=0.0, unit="Hz")
    #: A qdot_safe older than this (since it arrived) is stale: the arm ramps down to rest.
    watchdog_s: float = bounded(0.05, le=1.0, unit="s")
    #: A qdot_safe whose source timestamp is already older than this when it arrives is
    #: rejected (e.g. commands queued during a short link outage and delivered late). Coarse
    #: on purpose: it must tolerate the clock offset between the safety and robot hosts
    #: (keep them NTP/PTP-synchronised); 0 disables the check.
    max_command_delay_s: float = bounded(0.25, ge=0.0, le=10.0, unit="s")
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
        real = self.backend in ("franky", "pylibfranka")
        if real and self.control_hz != FR3_CONTROL_HZ:
            raise ConfigError(
                "control_hz", f"the {self.backend} backend runs at the FR3's {FR3_CONTROL_HZ:g} Hz, got {self.control_hz}; set control_hz: 1000"
            )
        if real and not self.fake_robot and not self.robot_ip.strip():
            raise ConfigError("robot_ip", f"backend {self.backend!r} needs the FR3's address: set robot_ip (e.g. 172.16.0.2)")
        try:
            self.collision.validate("collision")
        except ValueError as exc:
            raise ConfigError("collision", str(exc)) from None
        f_max = min(self.max_acceleration / A_FR3, self.max_jerk / J_FR3)
        if not (math.isfinite(self.relative_dynamics_factor) and 0 < self.relative_dynamics_factor <= f_max + 1e-12):
            raise ConfigError(
                "relative_dynamics_factor",
                f"must be in (0, {f_max:.4g}] so franky's Ruckig is no looser than max_acceleration/max_jerk, got {self.relative_dynamics_factor}",
            )
        if self.state_hz > self.control_hz:
            raise ConfigError("state_hz", f"must be <= control_hz = {self.control_hz:g} Hz, got {self.state_hz}")
        ratio = self.control_hz / self.state_hz
        if abs(ratio - round(ratio)) > 1e-6 * ratio:
            raise ConfigError(
                "state_hz",
                f"control_hz / state_hz must be a whole number (a state every k control periods), "
                f"got {self.control_hz:g} / {self.state_hz:g} = {ratio:.4g}",
            )
        period = 1.0 / self.control_hz
        if not 2 * period <= self.watchdog_s:
            raise ConfigError(
                "watchdog_s", f"must be in [2 control periods = {2 * period:g}, 1] s, got {self.watchdog_s}"
            )
