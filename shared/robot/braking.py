"""Minimum-time jerk-limited braking of each joint (pure, vectorised, transport-free).

The robot bridge shapes every command into a stream whose acceleration stays within
``a_max`` and whose jerk stays within ``j_max`` (``services.robot_bridge.shaping``). Stopping a
joint that moves at velocity ``v`` with acceleration ``a`` therefore cannot happen at once: the
fastest stop (``v -> 0`` *and* ``a -> 0``) is a bang-zero-bang jerk profile

    phase 1: jerk -d j_max  until the acceleration reaches -d a_peak   (d: the braking side)
    phase 2: jerk 0         at -d a_peak for t2 (only if a_peak reached a_max)
    phase 3: jerk +d j_max  until the acceleration is back at 0, exactly when v reaches 0

with ``a_peak = min(a_max, sqrt(j_max |v| + a^2 / 2))``. This module gives its duration
(:func:`stop_time`), the distance travelled meanwhile (:func:`stop_distance`) and the phases
(:func:`stop_profile`); ruckig's velocity interface computes the same profile online, which
``tests/unit/test_braking.py`` checks. :func:`settle_reach` is the largest velocity change the
shaped stream can complete (starting and ending at zero acceleration) within a time window:
the safety filter's acceleration window uses it so that it never plans a change the bridge
cannot deliver before the next safety cycle.

All functions broadcast over joints (``v``, ``a``, ``a_max``, ``j_max`` may be scalars or
``(n,)`` arrays) and return arrays. Units: rad, rad/s, rad/s^2, rad/s^3, s. The input
acceleration must lie within ``[-a_max, a_max]`` (a shaped stream's always does); values
outside are clipped to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.robot import limits

__all__ = ["StopProfile", "settle_reach", "stop_distance", "stop_distance_from_cruise", "stop_profile", "stop_time"]


@dataclass(frozen=True)
class StopProfile:
    """The three phases of the fastest stop of each joint: ``durations`` and ``jerks`` are
    ``(3, n)`` (phase, joint); phase ``k`` applies ``jerks[k]`` for ``durations[k]`` s."""

    durations: np.ndarray
    jerks: np.ndarray
    v0: np.ndarray
    a0: np.ndarray

    @property
    def time(self) -> np.ndarray:
        return self.durations.sum(axis=0)

    def distance(self) -> np.ndarray:
        """Signed distance covered until rest (rad)."""
        return self.evaluate(self.time)[0]

    def evaluate(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(displacement, velocity, acceleration)`` at time ``t`` after the start (per joint;
        after the stop the joint rests)."""
        t = np.broadcast_to(np.asarray(t, dtype=float), self.v0.shape)
        p = np.zeros_like(self.v0)
        v = self.v0.copy()
        a = self.a0.copy()
        left = np.maximum(t, 0.0)
        for k in range(3):
            dt = np.minimum(left, self.durations[k])
            j = self.jerks[k]
            p = p + v * dt + a * dt**2 / 2 + j * dt**3 / 6
            v = v + a * dt + j * dt**2 / 2
            a = a + j * dt
            left = left - dt
        done = t >= self.time
        return p, np.where(done, 0.0, v), np.where(done, 0.0, a)


def _arrays(v, a, a_max, j_max):
    v = np.asarray(v, dtype=float)
    a_max = np.asarray(a_max, dtype=float)
    j_max = np.asarray(j_max, dtype=float)
    if np.any(~np.isfinite(a_max)) or np.any(a_max <= 0) or np.any(~np.isfinite(j_max)) or np.any(j_max <= 0):
        raise ValueError("a_max and j_max must be finite and > 0")
    shape = np.broadcast_shapes(v.shape, np.shape(a), a_max.shape, j_max.shape)
    v = np.broadcast_to(v, shape).astype(float)
    a = np.broadcast_to(np.asarray(a, dtype=float), shape).astype(float)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
        raise ValueError("v and a must be finite")
    a_max = np.broadcast_to(a_max, shape).astype(float)
    j_max = np.broadcast_to(j_max, shape).astype(float)
    return v, np.clip(a, -a_max, a_max), a_max, j_max


def stop_profile(v, a=0.0, a_max=limits.A_MAX, j_max=limits.J_MAX) -> StopProfile:
    """The fastest jerk-limited stop from velocity ``v`` and acceleration ``a`` (per joint)."""
    v, a, a_max, j_max = _arrays(v, a, a_max, j_max)
    # Velocity reached if the acceleration were only brought back to zero: its sign is the
    # side that still has to be braked (d = +1: v must decrease).
    v_settle = v + a * np.abs(a) / (2 * j_max)
    d = np.where(v_settle > 0, 1.0, np.where(v_settle < 0, -1.0, 0.0))
    vf, af = d * v, d * a  # in the frame where the stop needs negative acceleration
    peak = np.sqrt(np.maximum(0.0, j_max * vf + af**2 / 2))
    peak = np.minimum(peak, a_max)
    t1 = np.maximum(0.0, (af + peak) / j_max)
    t3 = peak / j_max
    t2 = np.maximum(0.0, (vf + (af**2 - 2 * peak**2) / (2 * j_max)) / a_max)
    t2 = np.where(peak >= a_max, t2, 0.0)
    # d == 0: already settling at v = 0 (or at rest): only bring a to zero.
    only = d == 0
    t1 = np.where(only, np.abs(a) / j_max, t1)
    t2 = np.where(only, 0.0, t2)
    t3 = np.where(only, 0.0, t3)
    j1 = np.where(only, -np.sign(a) * j_max, -d * j_max)
    durations = np.stack([t1, t2, t3])
    jerks = np.stack([j1, np.zeros_like(v), d * j_max])
    return StopProfile(durations, jerks, v, a)


def stop_time(v, a=0.0, a_max=limits.A_MAX, j_max=limits.J_MAX) -> np.ndarray:
    """Seconds to bring each joint to rest (velocity and acceleration zero)."""
    return stop_profile(v, a, a_max, j_max).time


def stop_distance(v, a=0.0, a_max=limits.A_MAX, j_max=limits.J_MAX) -> np.ndarray:
    """Signed distance (rad) each joint covers during its fastest stop."""
    return stop_profile(v, a, a_max, j_max).distance()


def stop_distance_from_cruise(v, a_max=limits.A_MAX, j_max=limits.J_MAX) -> np.ndarray:
    """:func:`stop_distance` for a motion at zero acceleration, in closed form (fast, vectorised).

    The stop's acceleration profile is then symmetric in time, so ``v(t) + v(T - t) = |v|`` and
    the distance is ``|v| T / 2`` with ``T = |v| / a_max + a_max / j_max`` when the peak reaches
    ``a_max`` (``|v| >= a_max^2 / j_max``) and ``T = 2 sqrt(|v| / j_max)`` before. Signed like ``v``.
    """
    v = np.asarray(v, dtype=float)
    a_max = np.asarray(a_max, dtype=float)
    j_max = np.asarray(j_max, dtype=float)
    speed = np.abs(v)
    full = speed >= a_max**2 / j_max
    T = np.where(full, speed / a_max + a_max / j_max, 2.0 * np.sqrt(speed / j_max))
    return np.sign(v) * speed * T / 2.0


def settle_reach(window_s, a_max=limits.A_MAX, j_max=limits.J_MAX) -> np.ndarray:
    """Largest ``|dv|`` a jerk-limited stream can complete within ``window_s`` seconds,
    starting and ending at zero acceleration: ``a_max (T - a_max / j_max)`` once the
    acceleration limit is reached (``T >= 2 a_max / j_max``), ``j_max T^2 / 4`` before."""
    t = np.asarray(window_s, dtype=float)
    a_max = np.asarray(a_max, dtype=float)
    j_max = np.asarray(j_max, dtype=float)
    if np.any(~np.isfinite(t)) or np.any(t < 0):
        raise ValueError(f"window_s must be finite and >= 0, got {window_s!r}")
    long = t >= 2 * a_max / j_max
    return np.where(long, a_max * (t - a_max / j_max), j_max * t**2 / 4)
