"""The bridge's last line of defence: command watchdog and rate limiter (pure, no transport).

Every control period (1 ms on the FR3) the bridge asks :meth:`Watchdog.step` what to send:

1. **Watchdog.** The last accepted ``qdot_safe`` is the target while it is *fresh*: its age
   (now minus its arrival time) is at most ``timeout_s`` (50 ms by default, a dozen safety
   cycles). A stale command, or none yet, gives the target zero: if the safety service dies,
   hangs or loses the network, the arm stops by itself.
2. **Rate limiter** (:class:`RateLimiter`), always, whatever the target: clip to the velocity
   limits, then move at most ``a_max * dt`` per period towards it (10 rad/s^2 * 1 ms = 0.01
   rad/s on the FR3, what libfranka accepts without a discontinuity error). The output never
   jumps, starts at zero, and a ramp from any velocity to zero takes at most
   ``ceil(max_i |dq_i| / (a_max_i dt))`` periods, i.e. ``max |dq| / a_max`` seconds.

So after the last command arrives the arm is at rest within ``timeout_s + max|dq| / a_max``
(plus one period): at most 0.05 + 0.526 s from the FR3's top joint speed.

Commands are checked *before* they can reach the limiter (:meth:`Watchdog.offer`): a
non-finite value or a wrong joint count is rejected and counted, and the previous command
keeps ageing as if the bad one never came.

Modes (``RobotState.mode``):

* ``"moving"``: following a fresh command (and not both commanded and at rest);
* ``"stopping"``: the command is stale or missing and the ramp to zero is under way;
* ``"stopped"``: output zero and target zero (at rest, by watchdog or by a zero command).

Times are integer nanoseconds of one monotonic clock (``time.monotonic_ns()`` in the bridge),
passed in by the caller: nothing here reads a clock, so every case is reproducible in tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MODES", "RateLimiter", "Watchdog", "WatchdogStep", "check_command"]

MODES: tuple[str, ...] = ("moving", "stopping", "stopped")


def check_command(qdot: object, n: int) -> tuple[np.ndarray | None, str]:
    """``(vector, "")`` for a usable command of ``n`` joints, else ``(None, reason)``."""
    try:
        v = np.array(qdot, dtype=float)
    except (TypeError, ValueError):
        return None, f"not a vector of numbers: {qdot!r:.80}"
    if v.shape != (n,):
        return None, f"expected {n} joint velocities, got shape {v.shape}"
    if not np.all(np.isfinite(v)):
        return None, f"non-finite joint velocity {v.tolist()}"
    return v, ""


class RateLimiter:
    """Velocity clip plus per-period acceleration limit; its output is the robot command.

    ``step(target)`` returns ``clip(clip(target, -v_max, v_max), out - a_max dt, out + a_max dt)``
    and remembers it. The clip to the acceleration window is last, so consecutive outputs
    never differ by more than ``a_max * dt`` (even if the limits were changed in between).
    Once ``|out - target| <= a_max dt`` the output equals the target exactly (so zero is
    reached exactly, not asymptotically).
    """

    def __init__(self, v_max: np.ndarray, a_max: np.ndarray, dt: float, initial: np.ndarray | None = None) -> None:
        v = np.asarray(v_max, dtype=float)
        a = np.asarray(a_max, dtype=float)
        if v.ndim != 1 or a.shape not in ((), v.shape):
            raise ValueError(f"v_max must be a vector and a_max a scalar or one per joint, got {v.shape}, {a.shape}")
        if not (np.all(np.isfinite(v)) and np.all(v > 0) and np.all(np.isfinite(a)) and np.all(a > 0)):
            raise ValueError("v_max and a_max must be finite and > 0")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.n = v.shape[0]
        self.v_max = v.copy()
        self.a_max = np.broadcast_to(a, v.shape).copy()
        self.dt = float(dt)
        self.max_change = self.a_max * self.dt
        self.output = np.zeros(self.n)
        if initial is not None:
            self.reset(initial)

    def reset(self, velocity: np.ndarray | None = None) -> None:
        """Restart from ``velocity`` (zero by default): e.g. the measured velocity at start."""
        if velocity is None:
            self.output = np.zeros(self.n)
            return
        v, why = check_command(velocity, self.n)
        if v is None:
            raise ValueError(f"reset velocity: {why}")
        self.output = v

    def step(self, target: np.ndarray) -> np.ndarray:
        """One period towards ``target`` (finite, shape (n,)); returns the new output (a copy)."""
        t = np.clip(target, -self.v_max, self.v_max)
        out = np.clip(t, self.output - self.max_change, self.output + self.max_change)
        self.output = out
        return out.copy()

    @property
    def at_rest(self) -> bool:
        return not np.any(self.output)

    def time_to_rest(self) -> float:
        """Seconds of ramp from the current output to zero (``max_i |out_i| / a_max_i``)."""
        return float(np.max(np.abs(self.output) / self.a_max)) if self.n else 0.0

    def periods_to_rest(self) -> int:
        """Periods of ramp from the current output to zero."""
        return int(np.max(np.ceil(np.abs(self.output) / self.max_change - 1e-9))) if self.n else 0


@dataclass(frozen=True)
class WatchdogStep:
    """What the watchdog decided for one period."""

    qdot: np.ndarray  # (n,) the command to send: the rate limiter's output
    target: np.ndarray  # (n,) what the limiter was asked for (the command, or zero)
    mode: str  # one of MODES
    fresh: bool  # the last accepted command was fresh
    age_s: float  # its age (inf if none was ever accepted)


class Watchdog:
    """Last accepted command + freshness rule + :class:`RateLimiter` (see the module docstring)."""

    def __init__(
        self,
        v_max: np.ndarray,
        a_max: np.ndarray,
        dt: float,
        timeout_s: float = 0.05,
    ) -> None:
        if not (np.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be > 0, got {timeout_s!r}")
        self.limiter = RateLimiter(v_max, a_max, dt)
        self.n = self.limiter.n
        self.timeout_s = float(timeout_s)
        self.timeout_ns = int(round(timeout_s * 1e9))
        self._command: np.ndarray | None = None
        self._recv_ns: int | None = None
        self._halted = False
        self._zero = np.zeros(self.n)
        #: Commands accepted, and rejected by reason ("shape", "non_finite", "halted").
        self.accepted = 0
        self.rejected: dict[str, int] = {}

    # -- input ---------------------------------------------------------------------------
    def offer(self, qdot: object, recv_ns: int) -> str:
        """Offer a command received at ``recv_ns``; returns ``""`` if accepted, else why not.

        A rejected command changes nothing: the previous one keeps ageing.
        """
        if self._halted:
            return self._reject("halted", "the bridge is stopping; commands are ignored")
        v, why = check_command(qdot, self.n)
        if v is None:
            return self._reject("non_finite" if "non-finite" in why else "shape", why)
        self._command = v
        self._recv_ns = int(recv_ns)
        self.accepted += 1
        return ""

    def halt(self) -> None:
        """Forget the command and ignore new ones: from now on the target is zero (shutdown)."""
        self._halted = True
        self._command = None

    @property
    def halted(self) -> bool:
        return self._halted

    # -- queries -------------------------------------------------------------------------
    @property
    def has_command(self) -> bool:
        """True once a command was accepted (even if it is stale now)."""
        return self._recv_ns is not None

    def age_s(self, now_ns: int) -> float:
        """Seconds since the last accepted command arrived (inf if none; never negative)."""
        if self._recv_ns is None:
            return float("inf")
        return max(0, now_ns - self._recv_ns) / 1e9

    def is_fresh(self, now_ns: int) -> bool:
        """Fresh means accepted, not halted, and ``now - recv <= timeout`` (boundary inclusive)."""
        return self._command is not None and now_ns - self._recv_ns <= self.timeout_ns

    @property
    def output(self) -> np.ndarray:
        """The last command sent (the limiter's output)."""
        return self.limiter.output.copy()

    # -- the period ----------------------------------------------------------------------
    def step(self, now_ns: int) -> WatchdogStep:
        """Decide this period's command."""
        fresh = self.is_fresh(now_ns)
        target = self._command if fresh else self._zero
        qdot = self.limiter.step(target)
        moving = bool(np.any(qdot)) or bool(np.any(target))
        if fresh:
            mode = "moving" if moving else "stopped"
        else:
            mode = "stopping" if moving else "stopped"
        return WatchdogStep(qdot=qdot, target=target.copy(), mode=mode, fresh=fresh, age_s=self.age_s(now_ns))

    def _reject(self, kind: str, why: str) -> str:
        self.rejected[kind] = self.rejected.get(kind, 0) + 1
        return why
