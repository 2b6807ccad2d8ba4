"""Franka Research 3 joint limits (Franka's FR3 datasheet and libfranka).

Two kinds of velocity bound exist on the FR3:

* the constant datasheet limits ``V_MAX`` (2.62 rad/s on joints 1-4, 5.26 / 4.18 / 5.26 on 5-7);
* the position-dependent limits of libfranka's ``rate_limiting.h``: close to a position limit
  the admissible speed shrinks so that the joint can still brake at the FR3 deceleration::

      upper_i(q) = min(vmax_i, max(0, -c_i + sqrt(max(0, k_i (a_i - q_i)))))
      lower_i(q) = max(-vmax_i, min(0,  c_i - sqrt(max(0, k_i (q_i - b_i)))))

  with ``k = 2 * deceleration`` and ``a_i`` / ``b_i`` the hard stops. Both curves reach zero a
  little inside the hard stop, so a velocity inside them never drives a joint past it.

``velocity_bounds`` combines both with a position-limit barrier on the (tighter) software
limits ``Q_MIN``/``Q_MAX``: ``gamma_q (q_min - q) <= qdot <= gamma_q (q_max - q)``, which keeps
the joint inside its range for any integration step ``dt <= 1/gamma_q``. The result always
contains zero while q is inside its limits, so "stop" is always an admissible command.
"""

from __future__ import annotations

import numpy as np

N_JOINTS = 7

#: Software joint position limits (rad), Franka FR3 datasheet.
Q_MIN = np.array([-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159])
Q_MAX = np.array([2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159])
#: Maximum joint velocity (rad/s).
V_MAX = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
#: Maximum joint acceleration (rad/s^2) and jerk (rad/s^3).
A_MAX = np.full(N_JOINTS, 10.0)
J_MAX = np.full(N_JOINTS, 5000.0)
#: Real-time control period of the FR3 (s).
CONTROL_PERIOD = 1e-3

# libfranka rate_limiting.h (FR3): hard stops a (upper) and b (lower), offsets c, gains k.
_RL_UPPER_STOP = np.array([2.75010, 1.79180, 2.90650, -0.1458, 2.81010, 4.52050, 3.01960])
_RL_LOWER_STOP = np.array([-2.75010, -1.79180, -2.90650, -3.04810, -2.81010, 0.54092, -3.01960])
_RL_OFFSET = np.array([0.30, 0.20, 0.20, 0.30, 0.35, 0.35, 0.35])
_RL_GAIN = np.array([12.0, 5.17, 7.00, 8.00, 34.0, 11.0, 34.0])


def position_dependent_velocity_limits(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """libfranka's position-dependent FR3 velocity limits ``(lower, upper)`` at ``q``."""
    q = np.asarray(q, dtype=float)
    upper = np.minimum(
        V_MAX,
        np.maximum(0.0, -_RL_OFFSET + np.sqrt(np.maximum(0.0, _RL_GAIN * (_RL_UPPER_STOP - q)))),
    )
    lower = np.maximum(
        -V_MAX,
        np.minimum(0.0, _RL_OFFSET - np.sqrt(np.maximum(0.0, _RL_GAIN * (q - _RL_LOWER_STOP)))),
    )
    return lower, upper


def velocity_bounds(
    q: np.ndarray,
    q_min: np.ndarray = Q_MIN,
    q_max: np.ndarray = Q_MAX,
    v_max: np.ndarray = V_MAX,
    gamma_q: float = 10.0,
    rate_limits: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Joint velocity box ``(lo, hi)`` admissible at ``q``.

    Intersection of the constant limits, libfranka's position-dependent limits (when
    ``rate_limits``; FR3 only) and the position barrier ``gamma_q (q_lim - q)``. If q is
    outside a limit the box points back inside (``hi < 0`` above ``q_max``), and it is never
    empty because ``q_min < q_max``.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != np.shape(q_min):  # (n,) or a batch (..., n)
        raise ValueError(f"q must have shape {np.shape(q_min)} (or a batch of them), got {q.shape}")
    if not np.isfinite(q).all():
        raise ValueError("q contains non-finite values")
    # The barrier term is clipped to the datasheet speed on both sides, so even far outside a
    # limit the box never asks for more than v_max.
    lo = np.clip(gamma_q * (q_min - q), -v_max, v_max)
    hi = np.clip(gamma_q * (q_max - q), -v_max, v_max)
    if rate_limits:
        rl_lo, rl_hi = position_dependent_velocity_limits(q)
        lo = np.maximum(lo, rl_lo)
        hi = np.minimum(hi, rl_hi)
    # Outside the range the barrier and the rate-limit curves can cross; keep the box
    # non-empty and pointing back inside.
    lo = np.minimum(lo, hi)
    return lo, hi
