"""Command freshness: which target the shaping stage gets this period (pure, no transport).

The last accepted ``qdot_safe`` is the target while it is *fresh*: it arrived at most
``timeout_s`` ago (50 ms by default, a dozen safety cycles) **and** the robot state it was
computed from (``state_stamp_ns``, stamped by this bridge's clock) is at most
``max_state_age_s`` old now, at the point of use. Otherwise the target is ``None``: the shaping
stage (:mod:`services.robot_bridge.shaping`) brakes in minimum time within the limits. So if
the safety service dies, hangs or loses the network the arm stops by itself, and a command
computed from an old state is never applied, whatever the hosts' clocks say.

Times are integer nanoseconds passed in by the caller (``time.monotonic_ns()`` and the
bridge's wall clock derived from it): nothing here reads a clock.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np

from shared.reason import Reason

__all__ = ["Watchdog", "WatchdogRejectKind", "check_command"]


class WatchdogRejectKind(StrEnum):
    """Why the watchdog did not take a command (the keys of ``Watchdog.rejected``)."""

    HALTED = "halted"  # the bridge is shutting down
    SHAPE = "shape"  # not a vector of numbers, or not one value per joint
    NON_FINITE = "non_finite"
    FAULT = "fault"  # the bridge is in mode fault (counted by the bridge)


def check_command(qdot: object, n: int) -> tuple[np.ndarray | None, Reason[WatchdogRejectKind] | None]:
    """``(vector, None)`` for a usable command of ``n`` joints, else ``(None, reason)``."""
    try:
        v = np.array(qdot, dtype=float)
    except (TypeError, ValueError):
        return None, Reason(WatchdogRejectKind.SHAPE, f"not a vector of numbers: {qdot!r:.80}")
    if v.shape != (n,):
        return None, Reason(WatchdogRejectKind.SHAPE, f"expected {n} joint velocities, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        return None, Reason(WatchdogRejectKind.NON_FINITE, f"non-finite joint velocity {v.tolist()}")
    return v, None


class Watchdog:
    """Last accepted command + the two freshness rules (module docstring)."""

    def __init__(self, n: int, timeout_s: float = 0.05, max_state_age_s: float = 0.05) -> None:
        if not (np.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        if not (np.isfinite(max_state_age_s) and max_state_age_s > 0):
            raise ValueError(f"max_state_age_s must be > 0, got {max_state_age_s!r}")
        self.n = n
        self.timeout_s = float(timeout_s)
        self.timeout_ns = int(round(timeout_s * 1e9))
        self.max_state_age_ns = int(round(max_state_age_s * 1e9))
        self._command: np.ndarray | None = None
        self._recv_ns: int | None = None
        self._state_stamp_ns = 0
        self._halted = False
        self.accepted = 0
        #: Rejections by kind (``WatchdogRejectKind`` values).
        self.rejected: dict[str, int] = {}
        #: Periods in which a fresh command was not used because its state was too old.
        self.state_too_old = 0

    def offer(self, qdot: object, recv_ns: int, state_stamp_ns: int = 0) -> Reason[WatchdogRejectKind] | None:
        """Offer a command; None if accepted, else why not (the previous one keeps ageing)."""
        if self._halted:
            return self.reject(Reason(WatchdogRejectKind.HALTED, "the bridge is stopping; commands are ignored"))
        v, why = check_command(qdot, self.n)
        if v is None:
            return self.reject(why)
        self._command = v
        self._recv_ns = int(recv_ns)
        self._state_stamp_ns = int(state_stamp_ns)
        self.accepted += 1
        return None

    def forget(self) -> None:
        """Drop the held command (after a fault: only a new command may move the arm)."""
        self._command = None

    def halt(self) -> None:
        """Forget the command and ignore new ones (shutdown)."""
        self._halted = True
        self._command = None

    @property
    def halted(self) -> bool:
        return self._halted

    @property
    def has_command(self) -> bool:
        return self._recv_ns is not None

    def age_s(self, now_ns: int) -> float:
        """Seconds since the last accepted command arrived (inf if none; never negative)."""
        if self._recv_ns is None:
            return float("inf")
        return max(0, now_ns - self._recv_ns) / 1e9

    def target(self, now_ns: int, wall_now_ns: int) -> np.ndarray | None:
        """The command if it is fresh by both rules, else None (brake)."""
        if self._command is None or now_ns - self._recv_ns > self.timeout_ns:
            return None
        if wall_now_ns - self._state_stamp_ns > self.max_state_age_ns:
            if np.any(self._command):
                self.state_too_old += 1
            return None
        return self._command

    def reject(self, why: Reason[WatchdogRejectKind]) -> Reason[WatchdogRejectKind]:
        """Count a rejection under its kind's value and return it."""
        key = why.kind.value
        self.rejected[key] = self.rejected.get(key, 0) + 1
        return why
