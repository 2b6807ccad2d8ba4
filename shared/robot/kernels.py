"""Compiled (numba) kernels of the robot model's hot path; the NumPy code is the reference.

The safety step runs every control cycle; at the paper's size the NumPy version of these few
lines costs more than the QP (array creation, broadcasting, small temporaries). The kernels do
the same arithmetic in loops, compiled once per environment (``cache=True``: the first import
compiles for a few seconds, later imports load the cache).

* :func:`points` - positions ``p = R_b c + t_b`` and positional Jacobians
  ``J_p = (J_v - [p]_x J_w) * mask`` of points rigidly attached to joint bodies
  (``shared.robot.model``);
* :func:`chain` - the joints' world poses and their world-frame Jacobian ``J = [J_v; J_w]``
  (what Pinocchio's ``computeJointJacobians`` gives) for a tree of revolute joints;
* :func:`box_axes` - each primitive's axes in the world frame, ``axes_body R^T`` of its body;
* :func:`velocity_bounds` - the joint-velocity box of ``shared.robot.limits.velocity_bounds``;
* :func:`shaping_bounds`, :func:`shaping_target`, :func:`shaping_settle` - the robot bridge's
  jerk-limited shaping stage around its ruckig call (``services.robot_bridge.shaping``);
* :func:`arm_step`, :func:`command_violations` - the simulated arm's period and the simulated
  backend's command checks (``shared.robot.kinematic``, ``services.robot_bridge.backends.sim``);
* :func:`finite` - ``np.isfinite(x).all()`` of a joint vector, without the ufunc's and the
  reduction's fixed cost (two of them per cycle).

:func:`plain` and :func:`owned` (plain Python) are the callers' side of the one compiled signature:
whether an array has the type the kernels are compiled for, and a copy into that type.

``ENABLED`` is False when numba is missing or ``HCBF_KERNELS=0``: callers then use the NumPy
reference, and ``tests/unit/test_kernels.py`` checks both give the same numbers.
"""

from __future__ import annotations

import os

import numpy as np

try:  # numba is a dependency; the reference path keeps a broken install usable (and testable)
    import numba
except ImportError:  # pragma: no cover - exercised only without numba
    numba = None

ENABLED: bool = numba is not None and os.environ.get("HCBF_KERNELS", "1") != "0"


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if numba is not None else fn


def plain(value, shape: tuple[int, ...]) -> bool:
    """A writable C-contiguous float64 ndarray of ``shape``: the one array type the kernels are
    compiled for (numba types a read-only or strided array apart: another type would compile
    another specialisation, seconds, inside the control loop)."""
    if type(value) is not np.ndarray or value.dtype != np.float64 or value.shape != shape:
        return False
    flags = value.flags
    return flags.c_contiguous and flags.writeable


def owned(value):
    """``value`` itself, or a C-ordered copy when it is a float64 ndarray that is read-only or
    strided (a broadcast, a slice, a frozen buffer): the array type :func:`plain` asks for, at the
    cost of a copy rather than of another compiled specialisation."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        flags = value.flags
        if not (flags.c_contiguous and flags.writeable):
            return np.array(value, order="C")
    return value


@_jit
def points(H, body, offsets, J, mask):  # pragma: no cover - compiled
    P = body.shape[0]
    n = J.shape[1]
    p = np.empty((P, 3))
    Jp = np.empty((P, 3, n))
    for k in range(P):
        b = body[k]
        ox, oy, oz = offsets[k, 0], offsets[k, 1], offsets[k, 2]
        x = H[b, 0, 0] * ox + H[b, 0, 1] * oy + H[b, 0, 2] * oz + H[b, 0, 3]
        y = H[b, 1, 0] * ox + H[b, 1, 1] * oy + H[b, 1, 2] * oz + H[b, 1, 3]
        z = H[b, 2, 0] * ox + H[b, 2, 1] * oy + H[b, 2, 2] * oz + H[b, 2, 3]
        p[k, 0], p[k, 1], p[k, 2] = x, y, z
        for c in range(n):
            mk = mask[k, c]
            wx, wy, wz = J[3, c], J[4, c], J[5, c]
            # J_v - [p]_x J_w = J_v + J_w x p
            Jp[k, 0, c] = (J[0, c] + wy * z - wz * y) * mk
            Jp[k, 1, c] = (J[1, c] + wz * x - wx * z) * mk
            Jp[k, 2, c] = (J[2, c] + wx * y - wy * x) * mk
    return p, Jp


@_jit
def angular(J, mask):  # pragma: no cover - compiled
    m = mask.shape[0]
    n = J.shape[1]
    Jw = np.empty((m, 3, n))
    for k in range(m):
        for c in range(n):
            Jw[k, 0, c] = J[3, c] * mask[k, c]
            Jw[k, 1, c] = J[4, c] * mask[k, c]
            Jw[k, 2, c] = J[5, c] * mask[k, c]
    return Jw


@_jit
def box_axes(axes_body, H, body):  # pragma: no cover - compiled
    """``axes[j] = axes_body[j] R_j^T`` with ``R_j = H[body[j], :3, :3]``: the rows of a box's
    axes (identity for other primitives) in the world frame (``RobotModel.compute``)."""
    m = axes_body.shape[0]
    out = np.empty((m, 3, 3))
    for j in range(m):
        b = body[j]
        for r in range(3):
            for c in range(3):
                out[j, r, c] = axes_body[j, r, 0] * H[b, c, 0] + axes_body[j, r, 1] * H[b, c, 1] \
                    + axes_body[j, r, 2] * H[b, c, 2]
    return out


@_jit
def velocity_bounds(q, q_min, q_max, v_max, gamma_q, rate_limits, rl_lower, rl_upper, rl_offset, rl_gain):  # pragma: no cover
    n = q.shape[0]
    lo = np.empty(n)
    hi = np.empty(n)
    for i in range(n):
        vm = v_max[i]
        a = min(max(gamma_q * (q_min[i] - q[i]), -vm), vm)
        b = min(max(gamma_q * (q_max[i] - q[i]), -vm), vm)
        if rate_limits:
            up = min(vm, max(0.0, -rl_offset[i] + np.sqrt(max(0.0, rl_gain[i] * (rl_upper[i] - q[i])))))
            dn = max(-vm, min(0.0, rl_offset[i] - np.sqrt(max(0.0, rl_gain[i] * (q[i] - rl_lower[i])))))
            a = max(a, dn)
            b = min(b, up)
        lo[i] = min(a, b)
        hi[i] = b
    return lo, hi



@_jit
def shaping_bounds(position, velocity, acceleration, a_max, j_max, v_max, margin, position_limits,
                   q_min, q_max, rl_vmax, rl_lower, rl_upper, rl_offset, rl_gain):  # pragma: no cover - compiled
    """``MotionShaper.target_bounds`` (``services.robot_bridge.shaping``): the velocity box of
    the next target. ``shared.robot.braking.stop_distance`` (stop_profile, then
    StopProfile.evaluate at its duration) and ``shared.robot.limits.
    position_dependent_velocity_limits`` per joint, in the reference's operation order."""
    n = position.shape[0]
    lo = np.empty(n)
    hi = np.empty(n)
    for i in range(n):
        h = max(0.0, v_max[i] - margin)
        low = -h
        if position_limits:
            am = a_max[i]
            jm = j_max[i]
            v = velocity[i]
            a = min(max(acceleration[i], -am), am)
            v_settle = v + a * abs(a) / (2 * jm)
            d = 1.0 if v_settle > 0 else (-1.0 if v_settle < 0 else 0.0)
            vf = d * v
            af = d * a
            peak = min(np.sqrt(max(0.0, jm * vf + af * af / 2)), am)
            if d == 0:  # already settling at v = 0: only bring a to zero
                t1 = abs(a) / jm
                t2 = 0.0
                t3 = 0.0
                j1 = -np.sign(a) * jm
            else:
                t1 = max(0.0, (af + peak) / jm)
                t3 = peak / jm
                t2 = max(0.0, (vf + (af * af - 2 * (peak * peak)) / (2 * jm)) / am) if peak >= am else 0.0
                j1 = -d * jm
            left = max(t1 + t2 + t3, 0.0)
            p = 0.0
            for k in range(3):
                if k == 0:
                    dur, jk = t1, j1
                elif k == 1:
                    dur, jk = t2, 0.0
                else:
                    dur, jk = t3, d * jm
                dt = min(left, dur)
                p = p + v * dt + a * (dt * dt) / 2 + jk * dt**3 / 6
                v = v + a * dt + jk * (dt * dt) / 2
                a = a + jk * dt
                left = left - dt
            q_stop = position[i] + p
            up = min(rl_vmax[i], max(0.0, -rl_offset[i] + np.sqrt(max(0.0, rl_gain[i] * (rl_upper[i] - q_stop)))))
            dn = max(-rl_vmax[i], min(0.0, rl_offset[i] - np.sqrt(max(0.0, rl_gain[i] * (q_stop - rl_lower[i])))))
            h = min(h, max(0.0, up - margin))
            low = max(low, min(0.0, dn + margin))
            if q_stop >= q_max[i]:
                h = 0.0
            if q_stop <= q_min[i]:
                low = 0.0
        lo[i] = low
        hi[i] = h
    return lo, hi


@_jit
def shaping_target(target, position, velocity, acceleration, a_max, j_max, v_max, margin, position_limits,
                   q_min, q_max, rl_vmax, rl_lower, rl_upper, rl_offset, rl_gain, out):  # pragma: no cover
    """The first half of ``MotionShaper.step`` (``services.robot_bridge.shaping``): ``target``
    (zeros when any entry is not finite) clipped into :func:`shaping_bounds`' box, written to
    ``out``. Returns ``(hold, valid)``: ``hold`` when the acceleration is zero and the clipped
    target equals the velocity (the period holds without ruckig), ``valid`` False when the
    target was replaced by zeros. The clip is ``np.minimum(np.maximum(t, lo), hi)``'s."""
    n = position.shape[0]
    lo, hi = shaping_bounds(position, velocity, acceleration, a_max, j_max, v_max, margin, position_limits,
                            q_min, q_max, rl_vmax, rl_lower, rl_upper, rl_offset, rl_gain)
    valid = True
    for i in range(n):
        if not np.isfinite(target[i]):
            valid = False
    hold = True
    for i in range(n):
        t = target[i] if valid else 0.0
        m = t if t >= lo[i] else lo[i]
        c = m if m <= hi[i] else hi[i]
        out[i] = c
        if acceleration[i] != 0.0 or c != velocity[i]:
            hold = False
    return hold, valid


@_jit
def shaping_settle(v, a, t, position, dt, out):  # pragma: no cover - compiled
    """The second half of ``MotionShaper.step``: snap an exact arrival (``|v - t| < 1e-12`` and
    ``|a| < 1e-9``: velocity ``t``, acceleration 0) and integrate ``position + v dt``. Writes the
    result twice into ``out`` (7 x n): rows 0-2 the shaper's new ``(v, a, position)``, rows 3-6
    the sample's ``(v, a, position, t)``, so both own their arrays without a copy each (numba
    boxes every returned array: ~3 us apiece here)."""
    n = v.shape[0]
    for i in range(n):
        vi = v[i]
        ai = a[i]
        ti = t[i]
        if abs(vi - ti) < 1e-12 and abs(ai) < 1e-9:
            vi = ti
            ai = 0.0
        p = position[i] + vi * dt
        out[0, i] = vi
        out[1, i] = ai
        out[2, i] = p
        out[3, i] = vi
        out[4, i] = ai
        out[5, i] = p
        out[6, i] = ti


@_jit
def arm_step(q, dq, cmd, q_min, q_max, v_max, a_max, dt, out):  # pragma: no cover - compiled
    """``KinematicArm.step`` (``shared.robot.kinematic``): the command (zeros when any entry is
    not finite) clipped to ``v_max`` and rate-limited to ``a_max dt`` around ``dq``; ``q``
    integrates it and is clamped to the limits, a clamped joint's velocity set to 0. Writes the
    new ``q`` and ``dq`` into ``out[0]`` and ``out[1]`` (``out`` may not alias the inputs) and
    returns ``(hit, valid)``; the reference's operations in its order."""
    n = q.shape[0]
    valid = True
    for i in range(n):
        if not np.isfinite(cmd[i]):
            valid = False
    q_out = out[0]
    dq_out = out[1]
    hit = False
    for i in range(n):
        c = cmd[i] if valid else 0.0
        vm = v_max[i]
        c = c if c >= -vm else -vm
        c = c if c <= vm else vm
        step = a_max[i] * dt
        low = dq[i] - step
        c = c if c >= low else low
        high = dq[i] + step
        c = c if c <= high else high
        x = q[i] + c * dt
        y = x if x >= q_min[i] else q_min[i]
        y = y if y <= q_max[i] else q_max[i]
        q_out[i] = y
        if y != x:  # clamped: that joint stops
            hit = True
            c = 0.0
        dq_out[i] = c
    return hit, valid


@_jit
def command_violations(cmd, previous, v_max, a_max, period_s, scale):  # pragma: no cover - compiled
    """``SimBackend.write``'s two checks, as a bit mask: 1 when ``|cmd| > v_max scale`` for a
    joint (velocity limit), 2 when ``|cmd - previous| > a_max period_s scale + 1e-12``
    (velocity discontinuity); the reference's expressions in their order."""
    mask = 0
    for i in range(cmd.shape[0]):
        if abs(cmd[i]) > v_max[i] * scale:
            mask |= 1
        if abs(cmd[i] - previous[i]) > a_max[i] * period_s * scale + 1e-12:
            mask |= 2
    return mask


@_jit
def finite(x):  # pragma: no cover - compiled
    """Every entry of the 1-D float array ``x`` is finite (``np.isfinite(x).all()``)."""
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@_jit
def chain(q, parents, placements, axes, idx_v, out_ids):  # pragma: no cover - compiled
    """``(H, J)``: the world poses ``oMi`` (4x4) of the joints ``out_ids`` of a tree of revolute
    joints, and the joints' spatial Jacobian in the world frame (6 x nv, ``[J_v; J_w]``).

    ``oMi = oMi[parent] placement_i Rot(axis_i, q[idx_v_i])`` (Rodrigues), joint 0 the
    universe: what Pinocchio's forward kinematics gives, without exporting its SE3 objects one
    by one (``RobotModel.compute``). Joint ``i``'s column of ``J`` is ``w_i = R_i axis_i`` (its
    world axis) and ``J_v = o_i x w_i`` (the velocity, at the world origin, of a rotation about
    that axis through the joint's origin ``o_i``): Pinocchio's ``computeJointJacobians``."""
    nj = parents.shape[0]
    J = np.zeros((6, q.shape[0]))
    H = np.empty((nj, 4, 4))
    for r in range(4):
        for c in range(4):
            H[0, r, c] = 1.0 if r == c else 0.0
    M = np.empty((4, 4))
    R = np.empty((3, 3))
    for i in range(1, nj):
        th = q[idx_v[i]]
        ux, uy, uz = axes[i, 0], axes[i, 1], axes[i, 2]
        c, s = np.cos(th), np.sin(th)
        t = 1.0 - c
        R[0, 0], R[0, 1], R[0, 2] = c + ux * ux * t, ux * uy * t - uz * s, ux * uz * t + uy * s
        R[1, 0], R[1, 1], R[1, 2] = uy * ux * t + uz * s, c + uy * uy * t, uy * uz * t - ux * s
        R[2, 0], R[2, 1], R[2, 2] = uz * ux * t - uy * s, uz * uy * t + ux * s, c + uz * uz * t
        P = placements[i]
        for r in range(3):  # M = placement_i [R 0; 0 1]
            for col in range(3):
                M[r, col] = P[r, 0] * R[0, col] + P[r, 1] * R[1, col] + P[r, 2] * R[2, col]
            M[r, 3] = P[r, 3]
        p = parents[i]
        for r in range(3):  # H_i = H_parent M
            for col in range(4):
                v = H[p, r, 0] * M[0, col] + H[p, r, 1] * M[1, col] + H[p, r, 2] * M[2, col]
                H[i, r, col] = v + H[p, r, 3] if col == 3 else v
        H[i, 3, 0], H[i, 3, 1], H[i, 3, 2], H[i, 3, 3] = 0.0, 0.0, 0.0, 1.0
        v = idx_v[i]
        wx = H[i, 0, 0] * ux + H[i, 0, 1] * uy + H[i, 0, 2] * uz
        wy = H[i, 1, 0] * ux + H[i, 1, 1] * uy + H[i, 1, 2] * uz
        wz = H[i, 2, 0] * ux + H[i, 2, 1] * uy + H[i, 2, 2] * uz
        ox, oy, oz = H[i, 0, 3], H[i, 1, 3], H[i, 2, 3]
        J[0, v], J[1, v], J[2, v] = oy * wz - oz * wy, oz * wx - ox * wz, ox * wy - oy * wx
        J[3, v], J[4, v], J[5, v] = wx, wy, wz
    out = np.empty((out_ids.shape[0], 4, 4))
    for k in range(out_ids.shape[0]):
        out[k] = H[out_ids[k]]
    return out, J
