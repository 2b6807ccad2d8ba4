"""Compiled (numba) kernels of the filter: the barrier rows and the per-QP bookkeeping.

:func:`rows` - the barrier rows; ``barrier.geometry_rows`` is the reference.

One pass over every (body part i, primitive j) pair computes the witness point (sphere centre,
closest point of a capsule's segment, closest point of a box, or its nearest face point when the
part is inside), the signed distance, the unit normal, ``h``, the row ``A J(w)`` and its
right-hand side, exactly as ``services.safety.barrier.geometry_rows`` documents; the NumPy version
is kept as the tested reference (``tests/unit/test_kernels.py``). ``ENABLED`` follows
``shared.robot.kernels.ENABLED`` (numba present, ``HCBF_KERNELS`` not 0).

:func:`braking` - the acceleration-aware barrier's reduction of each row
(``filter.braking_reduction`` is the reference).

:func:`fill_qp` and :func:`check_answer` - the padded, normalised QP rows of one working-set
round and the test of its answer (``services.safety.filter``: ``_solve_qp`` /
``_solve_working_set``, whose NumPy code is the reference the kernels are compared against).

:func:`pair_out_of_reach` - two strict rows no velocity of the box satisfies together
(``services.safety.reach`` is the reference).

:func:`stage_lower_bound` - the weak-duality bound that certifies a lexicographic stage's delta
(``filter.HierarchicalCBFFilter._stage_lower_bound`` is the reference).

:func:`polish` - the exact optimum of a QP from the active set ProxSuite's multipliers identify,
accepted only if it passes the KKT test (``services.safety.polish`` is the reference);
:func:`guess_multipliers` / :func:`previous_multipliers` / :func:`tight_multipliers` - the
multipliers of a guessed active set (the box-only optimum's, the one the cycle's previous QP
ended with, or the set an iterate holds tight), tried before / beside ProxSuite's own;
:func:`guessed` / :func:`polished_iterate` - those guesses and their polish in one call each.

:func:`dual_active_set` - Goldfarb-Idnani's dual active-set method on the same QPs
(``services.safety.dual_active_set`` is the reference); :func:`dual_solved` - it, then the
polish's KKT test of its optimum or the Farkas test of its certificate, in one call;
:func:`answer_qp` - a QP's fill, guesses and dual method in one call (``filter._solve_qp``);
:func:`working_set` - a stage's working-set rounds in one call while they need no ProxSuite
solve (``filter._solve_working_set``); :func:`lexicographic` - the staged solves of
``lexicographic`` mode in one call while no stage needs ProxSuite
(``filter.HierarchicalCBFFilter._lexicographic_python`` is the reference); :func:`stage_lp` - a
stage's exact LP optimum by a primal active-set method, the point its last pass is centred at
(``services.safety.stage_lp``, HiGHS, is the reference).

:func:`environment_planes` / :func:`environment_boxes` - the static planes' and boxes' rows
(``environment.Environment.rows`` is the reference).

:func:`most_imminent` - the secondary stage's most imminent obstacle
(``filter.HierarchicalCBFFilter._most_imminent`` is the reference).

:func:`violations` - an answer's largest row violation and each level's relaxation, for its
status and result (``filter.HierarchicalCBFFilter._violations`` is the reference).

:func:`separation` - the reaction-time separation of the service's body parts
(``services.safety.separation.separate`` is the reference).

:func:`step_rows` - a safety step up to the filter's first pass in one call: the robot model's
kernels (``shared.robot.kernels``: kinematics, points, joint box), the acceleration window, then
:func:`rows`, :func:`braking` and :func:`fast_check` (``services.safety.fused``; the step's
separate calls are the reference, and the step checks at start-up that both agree bit for bit:
numba's cache does not notice a change of the robot model's kernels in their own file).
"""

from __future__ import annotations

import numpy as np

from shared.robot.kernels import ENABLED, _jit
from shared.robot.kernels import angular as _angular
from shared.robot.kernels import box_axes as _box_axes
from shared.robot.kernels import chain as _chain
from shared.robot.kernels import finite as _finite
from shared.robot.kernels import points as _points
from shared.robot.kernels import velocity_bounds as _velocity_bounds

__all__ = ["ENABLED", "answer_qp", "braking", "check_answer", "core_vertex_count", "dual_active_set", "dual_solved",
           "environment_boxes", "environment_planes", "farkas", "fast_check", "fill_qp", "geometry_finite",
           "guess_multipliers", "guessed", "keep_active", "level_violation", "lexicographic", "min_per_owner",
           "most_imminent", "out_of_reach", "pair_out_of_reach", "polish", "polished_iterate",
           "previous_multipliers", "rows", "separation", "stage_layout", "stage_lower_bound", "step_rows",
           "tight_multipliers", "vectors_ok", "violations", "working_set"]

_MIN_DISTANCE = 1e-9
#: ``polish.ROUNDING``, as a literal: numba compiles a global in as a constant, and its cache
#: does not notice a change in another module (tests/unit/test_polish.py checks they agree).
_ROUNDING = 16 * 2.220446049250313e-16
_UNACTUATED = 1e-9
#: ``dual_active_set.START_TOLERANCE`` (a compile-time constant here; a test holds them equal).
_START_TOLERANCE = 1e-9
#: The solvers' ``dual`` argument: no dual active-set method, from the cold start only, warm from
#: the cycle's last polished set first (``FilterConfig.dual_active_set`` / ``dual_warm_start``).
DUAL_OFF, DUAL_COLD, DUAL_WARM = 0, 1, 2


@_jit
def rows(kind, A, B, R, Jc, Jw, axes, half, P, V, Ro, gamma, eps, sphere_only):  # pragma: no cover - compiled
    k = P.shape[0]
    m = A.shape[0]
    n = Jc.shape[2]
    C = np.empty((k * m, n))
    lower = np.empty(k * m)
    h = np.empty((k, m))
    dist = np.empty((k, m))
    normal = np.empty((k, m, 3))
    actuated = np.empty(k * m, dtype=np.bool_)
    rows_into(kind, A, B, R, Jc, Jw, axes, half, P, V, Ro, gamma, eps, sphere_only, C, lower, h, dist, normal,
              actuated)
    return C, lower, h, dist, normal, actuated


@_jit
def rows_into(kind, A, B, R, Jc, Jw, axes, half, P, V, Ro, gamma, eps, sphere_only, C, lower, h, dist, normal,
              actuated):  # pragma: no cover - compiled
    """:func:`rows` into given arrays of its outputs' shapes (``step_rows``: the caller's buffers)."""
    k = P.shape[0]
    m = A.shape[0]
    n = Jc.shape[2]
    for i in range(k):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        for j in range(m):
            ax, ay, az = A[j, 0], A[j, 1], A[j, 2]
            inside = False
            if kind[j] == 2:  # box: clamp in the box frame (rows of axes = box axes)
                loc = np.empty(3)
                for r in range(3):
                    loc[r] = axes[j, r, 0] * (px - ax) + axes[j, r, 1] * (py - ay) + axes[j, r, 2] * (pz - az)
                inside = abs(loc[0]) < half[j, 0] and abs(loc[1]) < half[j, 1] and abs(loc[2]) < half[j, 2]
                if inside:  # the nearest face point
                    f = 0
                    gap = half[j, 0] - abs(loc[0])
                    for r in range(1, 3):
                        g = half[j, r] - abs(loc[r])
                        if g < gap:
                            gap, f = g, r
                    loc[f] = half[j, f] if loc[f] >= 0 else -half[j, f]
                else:
                    for r in range(3):
                        loc[r] = min(max(loc[r], -half[j, r]), half[j, r])
                wx = ax + axes[j, 0, 0] * loc[0] + axes[j, 1, 0] * loc[1] + axes[j, 2, 0] * loc[2]
                wy = ay + axes[j, 0, 1] * loc[0] + axes[j, 1, 1] * loc[1] + axes[j, 2, 1] * loc[2]
                wz = az + axes[j, 0, 2] * loc[0] + axes[j, 1, 2] * loc[1] + axes[j, 2, 2] * loc[2]
            else:  # sphere (b == a) or capsule: closest point of the segment
                sx, sy, sz = B[j, 0] - ax, B[j, 1] - ay, B[j, 2] - az
                l2 = sx * sx + sy * sy + sz * sz
                t = 0.0
                if l2 > 0.0:
                    t = ((px - ax) * sx + (py - ay) * sy + (pz - az) * sz) / l2
                    t = min(1.0, max(0.0, t))
                wx, wy, wz = ax + t * sx, ay + t * sy, az + t * sz
            dx, dy, dz = wx - px, wy - py, wz - pz
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            if d > _MIN_DISTANCE:
                nx, ny, nz = dx / d, dy / d, dz / d
            else:
                nx, ny, nz = 0.0, 0.0, 1.0
            if inside:  # signed distance, normal towards the outside
                d, nx, ny, nz = -d, -nx, -ny, -nz
            dist[i, j] = d
            normal[i, j, 0], normal[i, j, 1], normal[i, j, 2] = nx, ny, nz
            hij = d - R[j] - Ro[i] - eps
            h[i, j] = hij
            row = i * m + j
            # lever (w - a) x n: the witness is not the reference point of the primitive
            rx, ry, rz = wx - ax, wy - ay, wz - az
            cx, cy, cz = ry * nz - rz * ny, rz * nx - rx * nz, rx * ny - ry * nx
            norm1 = 0.0
            for c in range(n):
                v = nx * Jc[j, 0, c] + ny * Jc[j, 1, c] + nz * Jc[j, 2, c]
                if not sphere_only:
                    v += cx * Jw[j, 0, c] + cy * Jw[j, 1, c] + cz * Jw[j, 2, c]
                C[row, c] = v
                norm1 += abs(v)
            actuated[row] = norm1 > _UNACTUATED
            lower[row] = -gamma[i] * hij + nx * V[i, 0] + ny * V[i, 1] + nz * V[i, 2]


@_jit
def fill_qp(Crows, lower_rows, idx, group_of_row, weights, caps, perf, qdot_perf, lo, hi,
            C, lower, g, l_box, u_box, c, k_prev):  # pragma: no cover - compiled
    """The padded, scaled QP of ``filter._solve_qp`` over the rows ``idx``, in place.

    ``c_g = sqrt(perf / weights_g)`` (into ``c``); row ``r`` is ``[C_i, c_g e_g] / norm``
    (``e_g`` the unit vector of the row's relaxation group, none for strict rows) with
    ``lower_i / norm``; rows ``len(idx)..k_prev`` (the padding the previous fill used) are reset
    to ``0 >= -inf``; ``g = [-2 qdot_perf; 0]``, box ``[lo; 0] .. [hi; caps / c]``."""
    k = idx.shape[0]
    n = Crows.shape[1]
    nv = C.shape[1]
    for q in range(nv - n):
        c[q] = np.sqrt(perf / weights[q])
        u_box[n + q] = caps[q] / c[q]
    for j in range(n):
        g[j] = -2.0 * qdot_perf[j]
        l_box[j] = lo[j]
        u_box[j] = hi[j]
    for r in range(k):
        i = idx[r]
        s = 0.0
        for j in range(n):
            v = Crows[i, j]
            s += v * v
        grp = group_of_row[i]
        cg = 0.0
        if grp >= 0:
            cg = c[grp]
            s += cg * cg
        norm = np.sqrt(s)
        if norm < 1e-12:
            norm = 1.0
        for j in range(n):
            C[r, j] = Crows[i, j] / norm
        for j in range(n, nv):
            C[r, j] = 0.0
        if grp >= 0:
            C[r, n + grp] = cg / norm
        lower[r] = lower_rows[i] / norm
    for r in range(k, k_prev):
        for j in range(nv):
            C[r, j] = 0.0
        lower[r] = -np.inf


@_jit
def check_answer(x, Crows, lower_rows, group_of_row, active, working, lo, hi, tol, qdot):  # pragma: no cover
    """The working-set test of ``filter._solve_working_set`` on a solved QP's answer ``x``.

    ``qdot = clip(x[:n], lo, hi)`` (written to ``qdot``); per active row the slack
    ``C_i qdot - lower_i (+ delta_g(i))``. Rows with slack < -``tol`` not yet in ``working`` are
    added to it. Returns ``(grew, smallest slack of an active strict row)`` (``inf``: none)."""
    n = qdot.shape[0]
    for j in range(n):
        qdot[j] = min(max(x[j], lo[j]), hi[j])
    grew = False
    strict_min = np.inf
    for i in range(Crows.shape[0]):
        if not active[i]:
            continue
        s = 0.0
        for j in range(n):
            s += Crows[i, j] * qdot[j]
        s -= lower_rows[i]
        g = group_of_row[i]
        if g >= 0:
            s += x[n + g]
        elif s < strict_min:
            strict_min = s
        if s < -tol and not working[i]:
            working[i] = True
            grew = True
    return grew, strict_min


@_jit
def geometry_finite(a, b, Jc, Jw, radius):  # pragma: no cover - compiled
    """True if every entry of the geometry's arrays is finite and every radius >= 0 (the
    filter's input check in one pass; on False the caller's NumPy checks name the entry)."""
    m = a.shape[0]
    for j in range(m):
        r = radius[j]
        if not (np.isfinite(r) and r >= 0.0):
            return False
        for c in range(3):
            if not (np.isfinite(a[j, c]) and np.isfinite(b[j, c])):
                return False
    for J in (Jc, Jw):
        for j in range(J.shape[0]):
            for c in range(J.shape[1]):
                for i in range(J.shape[2]):
                    if not np.isfinite(J[j, c, i]):
                        return False
    return True


@_jit
def vectors_ok(qdot_perf, lo, hi):  # pragma: no cover - compiled
    """True if ``qdot_perf``, ``lo`` and ``hi`` are finite and ``lo <= hi``."""
    for i in range(lo.shape[0]):
        if not (np.isfinite(qdot_perf[i]) and np.isfinite(lo[i]) and np.isfinite(hi[i]) and lo[i] <= hi[i]):
            return False
    return True


@_jit
def out_of_reach(Crows, lower_rows, group_of_row, active, lo, hi, tol):  # pragma: no cover - compiled
    """True if an active strict row (group < 0) has ``max over the box of C_i qdot`` below
    ``lower_i - tol``: no velocity of the box satisfies it (``filter._solve_working_set``)."""
    n = lo.shape[0]
    for i in range(Crows.shape[0]):
        if not active[i] or group_of_row[i] >= 0:
            continue
        reach = 0.0
        for j in range(n):
            v = Crows[i, j]
            reach += v * hi[j] if v > 0.0 else v * lo[j]
        if reach < lower_rows[i] - tol:
            return True
    return False


@_jit
def farkas(z, Crows, lower_rows, idx, group_of_row, c, caps, lo, hi, tol):  # pragma: no cover - compiled
    """``filter._certified_infeasible`` (its NumPy code is the reference): True if the
    multipliers ``-z`` of the QP rows ``idx`` (normalised rows, so ``w_i = -z_i / |row_i|`` on the
    unnormalised ones) prove that no velocity of the box satisfies those rows within ``tol``.

    Only strict rows count, and relaxed rows of the groups ``g < caps.shape[0]`` (an empty
    ``caps``: strict rows only): such a row is ``C_i qdot + delta_g >= lower_i`` with ``0 <=
    delta_g <= caps_g`` (its scaled row's norm includes ``c_g``, as ``fill_qp`` builds it)."""
    k = idx.shape[0]
    n = lo.shape[0]
    groups = caps.shape[0]
    s = np.zeros(n)
    sd = np.zeros(groups)
    total = 0.0
    rhs = 0.0
    for r in range(k):
        i = idx[r]
        y = -z[r]
        grp = group_of_row[i]
        if not (y > 0.0) or grp >= groups or not np.isfinite(lower_rows[i]):
            continue
        norm = 0.0
        for j in range(n):
            norm += Crows[i, j] * Crows[i, j]
        if grp >= 0:
            norm += c[grp] * c[grp]
        norm = np.sqrt(norm)
        if norm < 1e-12:
            norm = 1.0
        w = y / norm
        total += w
        rhs += w * lower_rows[i]
        for j in range(n):
            s[j] += w * Crows[i, j]
        if grp >= 0:
            sd[grp] += w
    if not (total > 0.0) or not np.isfinite(total):
        return False
    reach = 0.0
    for j in range(n):
        v = s[j] / total
        reach += v * hi[j] if v > 0.0 else v * lo[j]
    for q in range(groups):
        if sd[q] > 0.0:
            if not np.isfinite(caps[q]):
                return False
            reach += sd[q] / total * caps[q]
    return reach < rhs / total - tol


@_jit
def braking(C, lower, normal, velocities, dq, a_max, j_max, v_max, fraction, actuated, aware,
            gamma):  # pragma: no cover - compiled
    """Add the acceleration-aware barrier's increments to ``lower`` in place: ``gamma_i * d_stop_r``
    on the body rows of the obstacles with ``aware_i`` (``services.safety.filter.braking_reduction``
    times gamma is the reference): ``v_c = min(A pdot, sum |C| v_max) - C dq``, ``a_r`` / ``j_r`` =
    ``fraction * sum |C| a_max`` / ``j_max``, ``d_stop = v_c T / 2`` with ``T = v_c / a_r + a_r /
    j_r`` once the peak reaches ``a_r`` (``v_c >= a_r^2 / j_r``), ``2 sqrt(v_c / j_r)`` before."""
    k = normal.shape[0]
    m = normal.shape[1]
    n = C.shape[1]
    for i in range(k):
        if not aware[i]:
            continue
        for j in range(m):
            r = i * m + j
            if not actuated[r]:
                continue
            closing = normal[i, j, 0] * velocities[i, 0] + normal[i, j, 1] * velocities[i, 1] \
                + normal[i, j, 2] * velocities[i, 2]
            escape = 0.0
            ar = 0.0
            jr = 0.0
            own = 0.0
            for c in range(n):
                a = abs(C[r, c])
                escape += a * v_max[c]
                ar += a * a_max[c]
                jr += a * j_max[c]
                own += C[r, c] * dq[c]
            ar *= fraction
            jr *= fraction
            v = min(closing, escape) - own
            if v <= 0.0 or ar <= 1e-9:
                continue
            if v >= ar * ar / jr:
                T = v / ar + ar / jr
            else:
                T = 2.0 * np.sqrt(v / jr)
            lower[r] += gamma[i] * v * T / 2.0


@_jit
def polish(C, lower, k, l_box, u_box, g, z, ptol, dtol, pivot_tol, active_tol, rounds, out, act_rows,
           act_state, act_lam):  # pragma: no cover
    """``services.safety.polish.polish`` (its NumPy code is the reference), into ``out``.

    Returns True if the active set of ``z``, after at most ``rounds`` corrections, gives a point
    passing the KKT test (``out`` is then that point, clipped to the box, and the set is in
    ``act_rows``: its count, then the rows strongest first, their multipliers in ``act_lam``, and
    ``act_state``: 0 free, 1 / 2 at the lower / upper bound), False otherwise (all four are then
    undefined). The rows' system
    is factorised in order (Cholesky, no BLAS), so the answer is the same bits for the same data
    and active set."""
    nv = g.shape[0]
    bucket = C.shape[0]
    if z.shape[0] != bucket + nv:
        return False
    state = np.zeros(nv, dtype=np.int64)  # 0 free, 1 at the lower bound, 2 at the upper one
    for j in range(nv):
        zb = z[bucket + j]
        if l_box[j] >= u_box[j] or zb < -active_tol:
            state[j] = 1
            if not np.isfinite(l_box[j]):
                return False
        elif zb > active_tol:
            state[j] = 2
            if not np.isfinite(u_box[j]):
                return False
    cap = k + rounds + 1
    rows = np.empty(cap, dtype=np.int64)
    weight = np.zeros(cap)
    na = 0
    for i in range(k):
        if z[i] < -active_tol and np.isfinite(lower[i]):
            rows[na] = i
            weight[na] = -z[i]
            na += 1
    x = np.zeros(nv)
    fuzz = np.zeros(nv)
    # At most nv rows are independent (kept in the system): the factor is nv x nv.
    L = np.zeros((nv, nv))
    ell = np.zeros(nv)
    lam = np.zeros(nv)
    for _ in range(rounds):
        # Strongest rows first (stable insertion sort, as the reference's sort).
        for a in range(1, na):
            r, w = rows[a], weight[a]
            b = a - 1
            while b >= 0 and weight[b] < w:
                rows[b + 1] = rows[b]
                weight[b + 1] = weight[b]
                b -= 1
            rows[b + 1] = r
            weight[b + 1] = w
        for j in range(nv):
            x[j] = l_box[j] if state[j] == 1 else (u_box[j] if state[j] == 2 else 0.0)
        scale = 1.0
        for a in range(na):
            s = 0.0
            for j in range(nv):
                if state[j] == 0:
                    s += C[rows[a], j] * C[rows[a], j]
            if s > scale:
                scale = s
        # Row-by-row Cholesky of C_AF C_AF^T; a row depending on the ones before is left out.
        kept = 0
        nfree = 0
        for j in range(nv):
            if state[j] == 0:
                nfree += 1
        for a in range(na):
            i = rows[a]
            if kept >= nfree:  # as many rows as free entries: any further row depends on them
                continue
            for p in range(kept):
                col = 0.0
                for j in range(nv):
                    if state[j] == 0:
                        col += C[i, j] * C[rows[p], j]
                for t in range(p):
                    col -= L[p, t] * ell[t]
                ell[p] = col / L[p, p]
            d = 0.0
            for j in range(nv):
                if state[j] == 0:
                    d += C[i, j] * C[i, j]
            for p in range(kept):
                d -= ell[p] * ell[p]
            if d < pivot_tol * scale:
                continue
            for p in range(kept):
                L[kept, p] = ell[p]
            L[kept, kept] = np.sqrt(d)
            rows[kept] = i
            weight[kept] = weight[a]
            kept += 1
        na = kept
        for a in range(na):  # L y = rhs, then L^T lam = y
            i = rows[a]
            r = lower[i]
            cg = 0.0
            for j in range(nv):
                if state[j] != 0:
                    r -= C[i, j] * x[j]
                else:
                    cg += C[i, j] * g[j]
            s = 2.0 * r + cg
            for p in range(a):
                s -= L[a, p] * lam[p]
            lam[a] = s / L[a, a]
        for a in range(na - 1, -1, -1):
            s = lam[a]
            for p in range(a + 1, na):
                s -= L[p, a] * lam[p]
            lam[a] = s / L[a, a]
        for j in range(nv):
            if state[j] == 0:
                ctl = 0.0
                for a in range(na):
                    ctl += C[rows[a], j] * lam[a]
                x[j] = (ctl - g[j]) / 2.0
        worst, at = -dtol, -1
        for a in range(na):
            if lam[a] < worst:
                worst, at = lam[a], a
        if at >= 0:  # drop the row with the most negative multiplier
            for a in range(at, na - 1):
                rows[a] = rows[a + 1]
                weight[a] = weight[a + 1]
            na -= 1
            continue
        for j in range(nv):  # the rounding allowance (the reference's ``fuzz``)
            t = 2.0 * abs(x[j]) + abs(g[j])
            for a in range(na):
                t += abs(C[rows[a], j]) * abs(lam[a])
            fuzz[j] = _ROUNDING * t
        worst, at = dtol, -1
        for j in range(nv):
            if state[j] == 0 or (state[j] == 1 and l_box[j] >= u_box[j]):
                continue
            s = 2.0 * x[j] + g[j]
            for a in range(na):
                s -= C[rows[a], j] * lam[a]
            wrong = (-s if state[j] == 1 else s) - fuzz[j]
            if wrong > worst:
                worst, at = wrong, j
        if at >= 0:  # free the most wrongly held bound
            state[at] = 0
            continue
        worst, at = ptol, -1
        for j in range(nv):
            if state[j] == 0:
                o = max(l_box[j] - x[j], x[j] - u_box[j]) - fuzz[j]
                if o > worst:
                    worst, at = o, j
        if at >= 0:  # hold the entry furthest outside the box
            state[at] = 1 if x[at] < l_box[at] else 2
            continue
        for j in range(nv):
            x[j] = min(max(x[j], l_box[j]), u_box[j])
        worst, at = -ptol, -1
        for i in range(k):
            if not np.isfinite(lower[i]):
                continue
            s = -lower[i]
            for j in range(nv):
                s += C[i, j] * x[j]
            for j in range(nv):
                if state[j] == 0:
                    s += abs(C[i, j]) * fuzz[j]
            if s < worst:
                worst, at = s, i
        if at >= 0:  # add the most violated row, factorised first (the reference's rule)
            if na >= cap:
                return False
            top = 0.0
            for a in range(na):
                if weight[a] > top:
                    top = weight[a]
            rows[na] = at
            weight[na] = top + 1.0
            na += 1
            continue
        for j in range(nv):
            out[j] = x[j]
            act_state[j] = state[j]
        act_rows[0] = na
        for a in range(na):
            act_rows[1 + a] = rows[a]
            act_lam[a] = lam[a]
        return True
    return False


@_jit
def _shortfall(C, lower, i, x):  # pragma: no cover - compiled
    """``lower_i - C_i x`` (how far row ``i`` is from holding at ``x``)."""
    s = lower[i]
    for j in range(x.shape[0]):
        s -= C[i, j] * x[j]
    return s


@_jit
def _box_guess(g, l_box, u_box, bucket, x, z):  # pragma: no cover - compiled
    """``x = clip(-g / 2, l_box, u_box)`` (the box-only optimum) and its box entries' guessed
    multipliers into ``z[bucket:]`` (-1 clipped at the lower bound, +1 at the upper); the row
    entries ``z[:bucket]`` zeroed."""
    for j in range(g.shape[0]):
        v = -0.5 * g[j]
        zb = 0.0
        if v < l_box[j]:
            v, zb = l_box[j], -1.0
        elif v > u_box[j]:
            v, zb = u_box[j], 1.0
        x[j] = v
        z[bucket + j] = zb
    for i in range(bucket):
        z[i] = 0.0


@_jit
def guess_multipliers(C, lower, k, l_box, u_box, g, z):  # pragma: no cover - compiled
    """``services.safety.polish.guess_multipliers`` (its NumPy code is the reference), into ``z``."""
    x = np.empty(g.shape[0])
    _box_guess(g, l_box, u_box, C.shape[0], x, z)
    for i in range(k):
        if np.isfinite(lower[i]):
            s = _shortfall(C, lower, i, x)
            if s > 0.0:
                z[i] = -s


@_jit
def previous_multipliers(idx, prev_rows, prev_state, n, C, lower, k, l_box, u_box, g, z):  # pragma: no cover
    """``services.safety.polish.previous_multipliers`` (its NumPy code is the reference), into ``z``."""
    bucket = C.shape[0]
    _box_guess(g, l_box, u_box, bucket, np.empty(g.shape[0]), z)  # the relaxation entries' guess
    count = prev_rows[0]
    for i in range(k):
        for a in range(count):
            if prev_rows[1 + a] == idx[i]:
                z[i] = -float(count - a)
                break
    for j in range(n):
        z[bucket + j] = -1.0 if prev_state[j] == 1 else (1.0 if prev_state[j] == 2 else 0.0)


@_jit
def tight_multipliers(C, lower, k, l_box, u_box, x, tol, z):  # pragma: no cover - compiled
    """``services.safety.polish.tight_multipliers`` (its NumPy code is the reference), into ``z``."""
    nv = x.shape[0]
    bucket = C.shape[0]
    for j in range(nv):
        zb = 0.0
        if x[j] <= l_box[j] + tol:
            zb = -1.0
        elif x[j] >= u_box[j] - tol:
            zb = 1.0
        z[bucket + j] = zb
    for i in range(bucket):
        z[i] = 0.0
    for i in range(k):
        if np.isfinite(lower[i]):
            s = _shortfall(C, lower, i, x)
            if s > -tol:
                z[i] = -1.0 - max(s, 0.0)


@_jit
def pair_out_of_reach(Crows, lower_rows, group_of_row, active, lo, hi, tol, limit):  # pragma: no cover
    """``services.safety.reach.pair_out_of_reach`` (its NumPy code is the reference)."""
    n = lo.shape[0]
    m = 0
    for i in range(Crows.shape[0]):
        if active[i] and group_of_row[i] < 0 and np.isfinite(lower_rows[i]):
            m += 1
    if m < 2:
        return False
    rows = np.empty(m, dtype=np.int64)
    margin = np.empty(m)
    m = 0
    for i in range(Crows.shape[0]):
        if active[i] and group_of_row[i] < 0 and np.isfinite(lower_rows[i]):
            r = 0.0
            for j in range(n):
                v = Crows[i, j]
                r += max(v * hi[j], v * lo[j])
            rows[m] = i
            margin[m] = r - lower_rows[i]
            m += 1
    order = np.argsort(margin, kind="mergesort")  # stable, as the reference
    count = min(m, limit)
    for p in range(count):
        i = rows[order[p]]
        for q in range(p + 1, count):
            k = rows[order[q]]
            li, lk = lower_rows[i], lower_rows[k]
            for t in range(n):
                d = Crows[i, t] - Crows[k, t]
                if not abs(d) > 1e-15:
                    continue
                a = -Crows[k, t] / d
                if not (0.0 < a < 1.0):
                    continue
                r = 0.0
                for j in range(n):
                    v = a * Crows[i, j] + (1.0 - a) * Crows[k, j]
                    r += max(v * hi[j], v * lo[j])
                if a * li + (1.0 - a) * lk - r > tol:
                    return True
    return False


@_jit
def stage_lower_bound(Crows, lower_rows, act_rows, act_lam, group_of_row, weights, caps, perf, stage_group, lo,
                      hi):  # pragma: no cover - compiled
    """``filter.HierarchicalCBFFilter._stage_lower_bound`` (its NumPy code is the reference):
    the weak-duality bound on a lexicographic stage's delta from the multipliers ``act_lam`` of
    the rows ``act_rows`` (count first), or 0."""
    count = act_rows[0]
    n = lo.shape[0]
    w = np.zeros(count)
    total = 0.0
    for a in range(count):
        i = act_rows[1 + a]
        lam = act_lam[a] if act_lam[a] > 0.0 else 0.0
        sq = 0.0
        for j in range(n):
            sq += Crows[i, j] * Crows[i, j]
        g = group_of_row[i]
        if g >= 0:
            sq += perf / weights[g]
        w[a] = lam / np.sqrt(max(sq, 1e-24))
        if g == stage_group:
            total += w[a]
    if not total > 0.0:
        return 0.0
    s = np.zeros(n)
    bound = 0.0
    for a in range(count):
        if not w[a] > 0.0:
            continue
        i = act_rows[1 + a]
        wa = w[a] / total
        low = lower_rows[i]
        g = group_of_row[i]
        if g >= 0 and g != stage_group:
            low -= caps[g]
        if not np.isfinite(low):
            return 0.0
        bound += wa * low
        for j in range(n):
            s[j] += wa * Crows[i, j]
    for j in range(n):
        bound -= max(s[j] * hi[j], s[j] * lo[j])
    return bound if bound > 0.0 else 0.0


#: :func:`stage_lp`'s cap on its active-set steps. Measured: 5-13 on the bench's LP states, at
#: most 52 on 2000 random stage LPs (up to 11 variables and 60 rows, half of them degenerate);
#: ~2.5 us a step at 360 rows, so a capped LP costs ~0.3 ms before the caller asks HiGHS.
LP_STEPS = 100


@_jit
def stage_lp(Crows, lower_rows, groups, active, caps, stage_group, lo, hi, start, steps, shift_limit,
             out):  # pragma: no cover - compiled
    """The exact LP optimum of a lexicographic stage (``filter._stage_lp_point``; HiGHS,
    ``services.safety.stage_lp``, is the reference): ``out[:n]`` its joint velocity (in the box),
    ``out[n:]`` its relaxations. True if found, False if not (a start off the stage's rows by more
    than ``shift_limit``, an unbounded or degenerate step, more than ``steps`` steps).

    Over ``x = [qdot; delta]`` (``delta_g`` for each of the stage's groups, ``caps``)::

        min  delta_s                              (s = stage_group)
        s.t. C_i qdot + delta_g(i) >= lower_i     (the rows taking part, ``active``; no delta
                                                    where ``groups`` is -1: strict)
             lo <= qdot <= hi,  0 <= delta_g <= caps_g

    A primal active-set method for few variables and many rows, every constraint written ``a_j^T
    x >= b_j``. It starts at ``start`` (the stage's last pass: feasible to the stage's check
    tolerance), each ``delta_g`` at its rows' largest need; a row the start breaks by at most
    ``shift_limit`` is moved onto it (so the optimum found is that of rows at most
    ``shift_limit`` looser: the point is a pass's centre, not an answer). With the working set
    ``W`` (independent normals, ``N^T = [a_j]_{j in W} = Q R``) each step:

    * ``d = -(I - Q Q^T) c``, the steepest descent of the cost that keeps ``W`` tight. If ``d !=
      0``: the ratio test ``alpha = min_{a_j^T d < 0} slack_j / -a_j^T d`` (an unbounded ray: no
      answer), ``x += alpha d``, the blocking constraint joins ``W`` (independent of it, since
      ``a_j^T d < 0`` while ``N d = 0``).
    * Else ``c = N^T lambda`` (``R lambda = Q^T c``): every ``lambda_j >= 0`` is the KKT
      condition, ``x`` is optimal; otherwise the constraint with a negative multiplier leaves
      ``W`` (after which ``a_j^T d = -lambda_j a_j^T P a_j > 0``: ``x`` moves off it).

    Bland's rule on both choices (the lowest index among the negative multipliers, and among the
    ratio test's ties) against cycling at degenerate vertices; ``steps`` bounds it anyway."""
    n = lo.shape[0]
    ng = caps.shape[0]
    nx = n + ng
    rows_total = Crows.shape[0]
    # numba checks no bounds: every shape first.
    if stage_group < 0 or stage_group >= ng or Crows.shape[1] != n or hi.shape[0] != n or start.shape[0] != n \
            or out.shape[0] != nx or lower_rows.shape[0] != rows_total or groups.shape[0] != rows_total \
            or active.shape[0] != rows_total:
        return False
    m = 0
    for i in range(Crows.shape[0]):
        if active[i] and np.isfinite(lower_rows[i]):
            if groups[i] >= ng:
                return False
            m += 1
    M = m + 2 * nx
    G = np.zeros((M, nx))
    b = np.zeros(M)
    valid = np.zeros(M, dtype=np.bool_)
    x = np.zeros(nx)
    for j in range(n):
        if not (np.isfinite(start[j]) and lo[j] <= hi[j]):
            return False
        x[j] = min(max(start[j], lo[j]), hi[j])
    r = 0
    for i in range(Crows.shape[0]):
        if not (active[i] and np.isfinite(lower_rows[i])):
            continue
        need = lower_rows[i]
        for j in range(n):
            G[r, j] = Crows[i, j]
            need -= Crows[i, j] * x[j]
        g = groups[i]
        if g >= 0:
            G[r, n + g] = 1.0
            if need > x[n + g]:
                x[n + g] = need
        b[r] = lower_rows[i]
        valid[r] = True
        r += 1
    for g in range(ng):
        if x[n + g] > caps[g]:
            x[n + g] = caps[g]
    for c in range(nx):
        G[m + c, c] = 1.0
        b[m + c] = lo[c] if c < n else 0.0
        valid[m + c] = True
        up = hi[c] if c < n else caps[c - n]
        if np.isfinite(up):
            G[m + nx + c, c] = -1.0
            b[m + nx + c] = -up
            valid[m + nx + c] = True
    slack = np.zeros(M)
    norms = np.zeros(M)
    for j in range(M):
        if not valid[j]:
            continue
        s = -b[j]
        sq = 0.0
        for t in range(nx):
            s += G[j, t] * x[t]
            sq += G[j, t] * G[j, t]
        norms[j] = np.sqrt(sq)
        if s < 0.0:
            if not s >= -shift_limit:
                return False
            b[j] += s  # the start holds it (module doc: looser by at most shift_limit)
            s = 0.0
        slack[j] = s
    ci = n + stage_group
    W = np.empty(nx, dtype=np.int64)
    w = 0
    in_w = np.zeros(M, dtype=np.bool_)
    Q = np.empty((nx, nx))
    Rt = np.zeros((nx, nx))
    lam = np.empty(nx)
    d = np.empty(nx)
    Gd = np.zeros(M)
    for _ in range(steps):
        # ``[G[W[0]] .. G[W[w-1]]] = Q R``, Gram-Schmidt twice (the dual method's); a normal
        # (numerically) in the span of the others: no answer.
        for k in range(w):
            _orthogonalise(Q, Rt, k, G, W[k])
            if not Rt[k, k] > 1e-10 * norms[W[k]]:
                return False
        dn = 0.0
        for t in range(nx):
            p = 0.0
            for k in range(w):
                p += Q[t, k] * Q[ci, k]  # (Q Q^T c)_t, c = e_ci
            d[t] = p - (1.0 if t == ci else 0.0)
            dn += d[t] * d[t]
        dn = np.sqrt(dn)
        if dn <= 1e-12:
            for k in range(w - 1, -1, -1):
                s = Q[ci, k]
                for i in range(k + 1, w):
                    s -= Rt[k, i] * lam[i]
                lam[k] = s / Rt[k, k]
            drop = -1
            for k in range(w):
                if lam[k] < -1e-10 and (drop < 0 or W[k] < W[drop]):
                    drop = k
            if drop < 0:  # KKT: optimal
                for j in range(n):
                    out[j] = min(max(x[j], lo[j]), hi[j])
                for j in range(n, nx):
                    out[j] = x[j]
                for j in range(nx):
                    if not np.isfinite(out[j]):
                        return False
                return True
            in_w[W[drop]] = False
            for k in range(drop, w - 1):
                W[k] = W[k + 1]
            w -= 1
            continue
        alpha = np.inf
        for j in range(M):
            Gd[j] = 0.0
            if not valid[j] or in_w[j]:
                continue
            s = 0.0
            for t in range(nx):
                s += G[j, t] * d[t]
            Gd[j] = s
            if s < -1e-12 * norms[j] * dn:
                step = max(slack[j], 0.0) / -s
                if step < alpha:
                    alpha = step
        if not alpha < np.inf:
            return False
        enter = -1
        limit = alpha + 1e-12 * (1.0 + alpha)
        for j in range(M):  # Bland: the lowest index among the ties
            if valid[j] and not in_w[j] and Gd[j] < -1e-12 * norms[j] * dn and \
                    max(slack[j], 0.0) / -Gd[j] <= limit:
                enter = j
                break
        for t in range(nx):
            x[t] += alpha * d[t]
        for j in range(M):
            slack[j] += alpha * Gd[j]  # 0 for the working set's and the unused constraints
        slack[enter] = 0.0
        W[w] = enter
        w += 1
        in_w[enter] = True
    return False


@_jit
def keep_active(idx, act_rows, act_lam, act_state, n, prev_rows, prev_lam, prev_state):  # pragma: no cover
    """Copy a polished QP's active set into the cycle's (``filter._polished``): its rows as
    indices ``idx`` of the cycle's rows (count first), their multipliers, the joints' box state."""
    count = act_rows[0]
    prev_rows[0] = count
    for a in range(count):
        prev_rows[1 + a] = idx[act_rows[1 + a]]
        prev_lam[a] = act_lam[a]
    for j in range(n):
        prev_state[j] = act_state[j]


@_jit
def _polish_kept(C, lower, k, l_box, u_box, g, z, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol, pivot_tol,
                 active_tol, rounds, out, act_rows, act_state, act_lam):  # pragma: no cover - compiled
    """``polish`` of the multipliers ``z``; on success its active set is kept (``keep_active``)."""
    if polish(C, lower, k, l_box, u_box, g, z, ptol, dtol, pivot_tol, active_tol, rounds, out, act_rows, act_state,
              act_lam):
        keep_active(idx, act_rows, act_lam, act_state, n, prev_rows, prev_lam, prev_state)
        return True
    return False


@_jit
def guessed(C, lower, k, l_box, u_box, g, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol, pivot_tol,
            active_tol, rounds, z, out, act_rows, act_state, act_lam):  # pragma: no cover - compiled
    """``filter.HierarchicalCBFFilter._guessed`` in one call (its NumPy path is the reference): the
    previous QP's active set (if ``prev_rows[0] >= 0``), then the box-only optimum's, each through
    ``polish``; on success the set is kept (``keep_active``) and True returned, ``out`` the point."""
    if prev_rows[0] >= 0:
        previous_multipliers(idx, prev_rows, prev_state, n, C, lower, k, l_box, u_box, g, z)
        if _polish_kept(C, lower, k, l_box, u_box, g, z, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol,
                        pivot_tol, active_tol, rounds, out, act_rows, act_state, act_lam):
            return True
    guess_multipliers(C, lower, k, l_box, u_box, g, z)
    return _polish_kept(C, lower, k, l_box, u_box, g, z, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol,
                        pivot_tol, active_tol, rounds, out, act_rows, act_state, act_lam)


@_jit
def polished_iterate(C, lower, k, l_box, u_box, g, zi, xi, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol,
                     pivot_tol, active_tol, tight_tol, rounds, z, out, act_rows, act_state,
                     act_lam):  # pragma: no cover - compiled
    """``filter.HierarchicalCBFFilter._polished_iterate`` in one call: the active set of a
    ProxSuite iterate's multipliers ``zi``, else the set its primal ``xi`` holds tight."""
    if _polish_kept(C, lower, k, l_box, u_box, g, zi, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol,
                    pivot_tol, active_tol, rounds, out, act_rows, act_state, act_lam):
        return True
    if xi.shape[0] != g.shape[0]:
        return False
    tight_multipliers(C, lower, k, l_box, u_box, xi, tight_tol, z)
    return _polish_kept(C, lower, k, l_box, u_box, g, z, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol,
                        pivot_tol, active_tol, rounds, out, act_rows, act_state, act_lam)


@_jit
def _orthogonalise(Q, R, a, N, c):  # pragma: no cover - compiled
    """``dual_active_set._orthogonalise``: column ``a`` of ``N_A = Q R`` from normal ``N[c]``."""
    nv = Q.shape[0]
    v = np.empty(nv)
    for j in range(nv):
        v[j] = N[c, j]
    for b in range(nv):
        R[b, a] = 0.0
    for _ in range(2):
        for b in range(a):
            t = 0.0
            for j in range(nv):
                t += Q[j, b] * v[j]
            R[b, a] += t
            for j in range(nv):
                v[j] -= Q[j, b] * t
    norm = 0.0
    for j in range(nv):
        norm += v[j] * v[j]
    norm = np.sqrt(norm)
    R[a, a] = norm
    for j in range(nv):
        Q[j, a] = v[j] / norm


@_jit
def _project_out(Q, q, w):  # pragma: no cover - compiled
    """``w -= Q_q Q_q^T w`` column by column (one Gram-Schmidt pass against ``Q``'s first ``q``)."""
    for a in range(q):
        t = 0.0
        for j in range(w.shape[0]):
            t += Q[j, a] * w[j]
        for j in range(w.shape[0]):
            w[j] -= Q[j, a] * t


@_jit
def _warm_start(N, b, m, g, z, slot, sign, dep_tol, Q, R, act, is_act, u, x):  # pragma: no cover
    """``dual_active_set._warm_start``: the start ``z`` marks into ``act`` / ``is_act`` / ``u`` /
    ``x`` and its factor ``Q R``; returns its size, or -1 when it is not dual feasible (then
    ``Q``, ``R``, ``is_act`` to be reset)."""
    nv = g.shape[0]
    w = np.empty(nv)
    q = 0
    for cc in range(m):
        if z[slot[cc]] * sign[cc] <= 0.0:
            continue
        for j in range(nv):
            w[j] = N[cc, j]
        _project_out(Q, q, w)
        _project_out(Q, q, w)
        ww, vv = 0.0, 0.0
        for j in range(nv):
            ww += w[j] * w[j]
            vv += N[cc, j] * N[cc, j]
        if q >= nv or ww <= dep_tol * vv:
            continue  # depends on the constraints before it
        _orthogonalise(Q, R, q, N, cc)
        act[q] = cc
        is_act[cc] = True
        q += 1
    if q == 0:
        return -1
    y = np.empty(q)
    for a in range(q):  # R^T y = 2 b_A + N_A g
        t = 2.0 * b[act[a]]
        for j in range(nv):
            t += N[act[a], j] * g[j]
        for e in range(a):
            t -= R[e, a] * y[e]
        y[a] = t / R[a, a]
    top = 1.0
    for a in range(q - 1, -1, -1):  # R u = y
        t = y[a]
        for e in range(a + 1, q):
            t -= R[a, e] * u[e]
        u[a] = t / R[a, a]
        if abs(u[a]) > top:
            top = abs(u[a])
    for a in range(q):
        if u[a] < -_START_TOLERANCE * top:
            return -1
    for j in range(nv):
        t = -g[j]
        for a in range(q):
            t += N[act[a], j] * u[a]
        x[j] = t / 2.0
    for a in range(q):
        if u[a] < 0.0:
            u[a] = 0.0
    return q


@_jit
def dual_active_set(C, lower, k, l_box, u_box, g, steps, vtol, dep_tol, rate_tol, z, warm):  # pragma: no cover
    """``services.safety.dual_active_set.solve`` (its NumPy code is the reference): 1 optimal
    (``z`` its multipliers), 2 infeasible (``z``'s rows: ``-y`` of the certificate), 0 undecided;
    with ``warm``, from the set ``z`` marks on entry where it is dual feasible."""
    nv = g.shape[0]
    bucket = C.shape[0]
    m_max = k + 2 * nv
    N = np.zeros((m_max, nv))
    b = np.empty(m_max)
    slot = np.empty(m_max, dtype=np.int64)
    sign = np.empty(m_max)
    m = 0
    for i in range(k):
        if np.isfinite(lower[i]):
            for j in range(nv):
                N[m, j] = C[i, j]
            b[m], slot[m], sign[m] = lower[i], i, -1.0
            m += 1
    for j in range(nv):
        if np.isfinite(l_box[j]):
            N[m, j] = 1.0
            b[m], slot[m], sign[m] = l_box[j], bucket + j, -1.0
            m += 1
    for j in range(nv):
        if np.isfinite(u_box[j]):
            N[m, j] = -1.0
            b[m], slot[m], sign[m] = -u_box[j], bucket + j, 1.0
            m += 1
    x = np.empty(nv)
    for j in range(nv):
        x[j] = -0.5 * g[j]
    act = np.empty(nv, dtype=np.int64)
    is_act = np.zeros(m, dtype=np.bool_)
    u = np.zeros(nv)
    Q = np.zeros((nv, nv))
    R = np.zeros((nv, nv))
    d = np.zeros(nv)
    r = np.zeros(nv)
    direction = np.empty(nv)
    q = 0
    if warm:
        q = _warm_start(N, b, m, g, z, slot, sign, dep_tol, Q, R, act, is_act, u, x)
        if q < 0:  # not dual feasible: the cold start
            q = 0
            Q[:] = 0.0
            R[:] = 0.0
            is_act[:] = False
            for j in range(nv):
                x[j] = -0.5 * g[j]
    taken = 0
    while True:
        p, s_p = -1, -vtol
        for cc in range(m):
            if is_act[cc]:
                continue
            sc = -b[cc]
            for j in range(nv):
                sc += N[cc, j] * x[j]
            if sc < s_p:
                p, s_p = cc, sc
        if p < 0:
            for i in range(bucket + nv):
                z[i] = 0.0
            for a in range(q):
                z[slot[act[a]]] = sign[act[a]] * u[a]
            return 1
        u_p = 0.0
        while True:
            taken += 1
            if taken > steps:
                return 0
            for a in range(q):  # d = Q^T n_p
                t = 0.0
                for j in range(nv):
                    t += Q[j, a] * N[p, j]
                d[a] = t
            for j in range(nv):  # direction = n_p - Q d, projected once more
                t = N[p, j]
                for a in range(q):
                    t -= Q[j, a] * d[a]
                direction[j] = t
            _project_out(Q, q, direction)
            for a in range(q - 1, -1, -1):  # R r = d
                t = d[a]
                for e in range(a + 1, q):
                    t -= R[a, e] * r[e]
                r[a] = t / R[a, a]
            t1, drop = np.inf, -1
            for a in range(q):
                if r[a] > rate_tol and u[a] / r[a] < t1:
                    t1, drop = u[a] / r[a], a
            zz, nn = 0.0, 0.0
            for j in range(nv):
                zz += direction[j] * direction[j]
                nn += N[p, j] * N[p, j]
            if zz <= dep_tol * nn or q >= nv:
                if drop < 0:  # the Farkas certificate: 1 on p, -r on the active set
                    for i in range(bucket + nv):
                        z[i] = 0.0
                    if slot[p] < bucket:
                        z[slot[p]] = -1.0
                    for a in range(q):
                        if slot[act[a]] < bucket:
                            z[slot[act[a]]] = r[a]
                    return 2
                t = t1
            else:
                t2 = -s_p / (0.5 * zz)
                t = t1 if t1 < t2 else t2
                h = 0.5 * t
                for j in range(nv):
                    x[j] += h * direction[j]
                if t2 <= t1:  # p joins the active set
                    for a in range(q):
                        u[a] -= t * r[a]
                    u[q] = u_p + t
                    act[q] = p
                    is_act[p] = True
                    _orthogonalise(Q, R, q, N, p)
                    q += 1
                    break
            for a in range(q):
                u[a] -= t * r[a]
            u_p += t
            is_act[act[drop]] = False
            for a in range(drop, q - 1):
                act[a] = act[a + 1]
                u[a] = u[a + 1]
            q -= 1
            for a in range(drop, q):
                _orthogonalise(Q, R, a, N, act[a])
            s_p = -b[p]
            for j in range(nv):
                s_p += N[p, j] * x[j]


@_jit
def dual_solved(C, lower, k, l_box, u_box, g, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol, pivot_tol,
                active_tol, rounds, steps, vtol, dep_tol, rate_tol, Crows, lower_rows, group_of_row, c, caps, lo,
                hi, check_tol, no_groups, warm, z, out, act_rows, act_state, act_lam):  # pragma: no cover - compiled
    """``filter.HierarchicalCBFFilter._dual`` in one call (its NumPy path is the reference): 1 if
    the dual active-set method's optimum passes the polish's KKT test (``out`` the point, its set
    kept as by ``guessed``), 2 if its certificate proves the strict rows infeasible, 3 if it
    proves the QP's rows (strict and capped relaxed) infeasible, 0 otherwise. With ``warm``, the
    method starts from the cycle's previous polished set (``previous_multipliers``)."""
    if warm:
        previous_multipliers(idx, prev_rows, prev_state, n, C, lower, k, l_box, u_box, g, z)
    status = dual_active_set(C, lower, k, l_box, u_box, g, steps, vtol, dep_tol, rate_tol, z, warm)
    if status == 1:
        if _polish_kept(C, lower, k, l_box, u_box, g, z, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol,
                        pivot_tol, active_tol, rounds, out, act_rows, act_state, act_lam):
            return 1
        return 0
    if status == 2:
        if farkas(z, Crows, lower_rows, idx, group_of_row, no_groups, no_groups, lo, hi, check_tol):
            return 2
        if caps.shape[0] and farkas(z, Crows, lower_rows, idx, group_of_row, c, caps, lo, hi, check_tol):
            return 3
    return 0


@_jit
def answer_qp(Crows, lower_rows, idx, group_of_row, weights, caps, perf, qdot_perf, lo, hi, C, lower, g, l_box,
              u_box, c, k_prev, guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol,
              guess_rounds, rounds, steps, vtol, dep_tol, rate_tol, check_tol, no_groups, z, out, act_rows,
              act_state, act_lam):  # pragma: no cover - compiled
    """``filter._solve_qp`` up to its ProxSuite call, in one call (its NumPy path is the
    reference): ``fill_qp``, then (``dual`` ``DUAL_WARM``, with a polished set in the cycle)
    ``dual_solved`` from that set, then (``guess``) ``guessed``, then (``dual`` not ``DUAL_OFF``)
    ``dual_solved`` from the cold start. Returns 1 (a guessed set's optimum) or 2 (the dual
    method's), ``out`` the point with the relaxation entries scaled back (``delta = c delta'``);
    3 / 4 (the dual method's proof that the strict rows / the QP's rows are infeasible); 0 (none:
    the QP is filled for ProxSuite)."""
    fill_qp(Crows, lower_rows, idx, group_of_row, weights, caps, perf, qdot_perf, lo, hi, C, lower, g, l_box, u_box,
            c, k_prev)
    k = idx.shape[0]
    n = Crows.shape[1]
    nv = C.shape[1]
    code = 0
    if dual == DUAL_WARM and prev_rows[0] >= 0:
        d = dual_solved(C, lower, k, l_box, u_box, g, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol, pivot_tol,
                        active_tol, rounds, steps, vtol, dep_tol, rate_tol, Crows, lower_rows, group_of_row, c, caps,
                        lo, hi, check_tol, no_groups, True, z, out, act_rows, act_state, act_lam)
        if d:
            code = d + 1
    if code == 0:
        if guess and guessed(C, lower, k, l_box, u_box, g, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol,
                             pivot_tol, active_tol, guess_rounds, z, out, act_rows, act_state, act_lam):
            code = 1
        elif dual:
            d = dual_solved(C, lower, k, l_box, u_box, g, idx, prev_rows, prev_state, prev_lam, n, ptol, dtol,
                            pivot_tol, active_tol, rounds, steps, vtol, dep_tol, rate_tol, Crows, lower_rows,
                            group_of_row, c, caps, lo, hi, check_tol, no_groups, False, z, out, act_rows, act_state,
                            act_lam)
            if d:
                code = d + 1
    if code == 1 or code == 2:
        for q in range(nv - n):
            out[n + q] *= c[q]
    return code


@_jit
def working_set(Crows, lower_rows, group_of_row, active, working, weights, caps, perf, qdot_perf, lo, hi, rounds,
                guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds,
                polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally,
                qdot):  # pragma: no cover - compiled
    """``filter._solve_working_set`` while no QP needs ProxSuite, in one call (its NumPy path is
    the reference): the row-wise reach test, then rounds of ``answer_qp`` (on fresh padded
    buffers) and ``check_answer``. Returns ``(code, round)``: 1 solved (``qdot`` the answer), 2 an
    answer that breaks a strict row by more than ``check_tol``, 3 a strict row out of reach, 4 / 5
    a QP proven infeasible by the dual method (strict rows / its rows), 6 out of rounds, 0 a QP
    neither the guesses nor the dual method decide (round ``round``: ProxSuite's turn, with
    ``working`` as it stands). ``tally`` counts the QPs answered (posed, guessed, dual)."""
    if out_of_reach(Crows, lower_rows, group_of_row, active, lo, hi, check_tol):
        return 3, 0
    n = Crows.shape[1]
    nv = n + weights.shape[0]
    rows_total = Crows.shape[0]
    for r in range(rounds):
        k = 0
        for i in range(rows_total):
            if working[i] and active[i]:
                k += 1
        idx = np.empty(k, dtype=np.int64)
        k = 0
        for i in range(rows_total):
            if working[i] and active[i]:
                idx[k] = i
                k += 1
        bucket = 4
        while bucket < k:
            bucket *= 2
        C = np.zeros((bucket, nv))
        lower = np.full(bucket, -np.inf)
        g = np.zeros(nv)
        l_box = np.zeros(nv)
        u_box = np.zeros(nv)
        c = np.zeros(nv)
        z = np.zeros(bucket + nv)
        x = np.empty(nv)
        act_rows = np.zeros(nv + 1, dtype=np.int64)
        act_state = np.zeros(nv, dtype=np.int64)
        act_lam = np.zeros(nv)
        code = answer_qp(Crows, lower_rows, idx, group_of_row, weights, caps, perf, qdot_perf, lo, hi, C, lower, g,
                         l_box, u_box, c, 0, guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol,
                         active_tol, guess_rounds, polish_rounds, steps, vtol, dep_tol, rate_tol, check_tol, no_groups,
                         z, x, act_rows, act_state, act_lam)
        if code == 0:
            return 0, r
        tally[0] += 1
        if code == 1:
            tally[1] += 1
        else:
            tally[2] += 1
        if code >= 3:
            return code + 1, r
        grew, strict_min = check_answer(x, Crows, lower_rows, group_of_row, active, working, lo, hi, grow_tol, qdot)
        if not grew:
            return (1 if strict_min >= -check_tol else 2), r
    return 6, rounds


#: ``lexicographic``'s outcomes: hand the cycle to the Python driver (nothing it did is kept), an
#: answer (in ``out``), no answer (the first relaxed stage failed: the hcbf chain's turn).
LEX_PYTHON, LEX_ANSWER, LEX_NONE = 0, 1, 2
#: ``lexicographic``'s stages of an answer, as the Python driver (``filter._lexicographic_python``) names them.
LEX_STAGES = ("primary", "lexicographic", "lexicographic_partial")
#: ``lexicographic``'s attempts (``attempts[a] = (kind, level)``), named as the Python driver names them.
LEX_ATTEMPTS = ("primary:solved", "primary:not-solved", "primary:deferred", "lex{}:kept", "lex{}:cap-infeasible",
                "lex{}:not-solved", "lex{}:solved", "tracking:solved", "tracking:not-solved", "lex{}:lp")
_PRIMARY_SOLVED, _PRIMARY_NOT_SOLVED, _PRIMARY_DEFERRED, _KEPT, _CAP_INFEASIBLE, _NOT_SOLVED, _SOLVED, \
    _TRACKING_SOLVED, _TRACKING_NOT_SOLVED, _LP = range(10)


@_jit
def _stage_solve(Crows, lower_rows, groups, active, working, weights, caps, perf, qdot_perf, lo, hi, polished, rounds,
                 guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds,
                 polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups,
                 tally):  # pragma: no cover - compiled
    """``filter._solve_working_set`` on the kernel path: ``(python, solved, qdot, proven,
    polished)``; ``python`` when the stage needs ProxSuite (``working_set``'s code 0), ``proven``
    its strict rows proven infeasible, ``polished`` the filter's ``_last_polished`` after it."""
    qdot = np.empty(lo.shape[0])
    code, _ = working_set(Crows, lower_rows, groups, active, working, weights, caps, perf, qdot_perf, lo, hi, rounds,
                          guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds,
                          polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally, qdot)
    if code == 0:
        return True, False, qdot, False, polished
    if code == 3:  # a strict row out of reach: the last polished answer stays what it was
        return False, False, qdot, True, polished
    return False, code == 1, qdot, code == 4, code != 4 and code != 5


@_jit
def _strict_stage(Crows, lower_rows, strict_groups, all_rows, working, perf, qdot_perf, lo, hi, polished, rounds, guess,
                  dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds,
                  polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally, attempts,
                  na):  # pragma: no cover - compiled
    """``filter._lexicographic_python``'s ``strict_solve``: the deferred strict stage, its attempt in
    ``attempts[na]`` (unless handed back); ``_stage_solve``'s outputs."""
    none = np.zeros(0)
    python, solved, qdot, proven, polished = _stage_solve(
        Crows, lower_rows, strict_groups, all_rows, working, none, none, perf, qdot_perf, lo, hi, polished, rounds,
        guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds,
        steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally)
    if not python:
        attempts[na, 0], attempts[na, 1] = (_PRIMARY_SOLVED if solved else _PRIMARY_NOT_SOLVED), 0
    return python, solved, qdot, proven, polished


@_jit
def _bound(Crows, lower_rows, groups, weights, caps, perf, stage_group, lo, hi, polished, prev_rows,
           prev_lam):  # pragma: no cover - compiled
    """``filter._stage_lower_bound`` on the kernel path."""
    if not polished or prev_rows[0] <= 0 or stage_group < 0:
        return 0.0
    return stage_lower_bound(Crows, lower_rows, prev_rows, prev_lam, groups, weights, caps, perf, stage_group, lo, hi)


@_jit
def _stage_run(Crows, lower_rows, level_of_row, groups, active, working, weights, caps, perf, qdot_perf, lo, hi,
               refine, stage_group, passes, lp_steps, relaxed_tol, lex_tol, polished, rounds, guess, dual, prev_rows,
               prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds, steps, vtol,
               dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally):  # pragma: no cover - compiled
    """``filter._lexicographic_python``'s ``run``: a stage's solve, then (``refine``: its level, else -1)
    the re-centred passes until a lower bound certifies its delta, then (not certified) one pass
    centred at the exact LP point. ``(python, solved, qdot, proven, polished, lp)``; ``lp`` when
    that pass's answer was kept (attempt ``lex<k>:lp``), ``python`` also when :func:`stage_lp`
    finds no LP point (the Python driver then asks HiGHS)."""
    python, solved, qdot, proven, polished = _stage_solve(
        Crows, lower_rows, groups, active, working, weights, caps, perf, qdot_perf, lo, hi, polished, rounds, guess,
        dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds, steps,
        vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally)
    if python or not solved or refine < 0:
        return python, solved, qdot, proven, polished, False
    v = level_violation(Crows, lower_rows, level_of_row, refine, qdot)
    certified = False
    for _ in range(passes - 1):
        if v <= relaxed_tol or v - _bound(Crows, lower_rows, groups, weights, caps, perf, stage_group, lo, hi, polished,
                                          prev_rows, prev_lam) <= lex_tol + 1e-3 * v:
            certified = True
            break
        python, ok, again, proven, polished = _stage_solve(
            Crows, lower_rows, groups, active, working, weights, caps, perf, qdot, lo, hi, polished, rounds, guess,
            dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds,
            steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally)
        if python:
            return True, False, qdot, proven, polished, False
        if not ok:
            break
        qdot = again
        v = level_violation(Crows, lower_rows, level_of_row, refine, qdot)
    if not certified and v > relaxed_tol and \
            v - _bound(Crows, lower_rows, groups, weights, caps, perf, stage_group, lo, hi, polished, prev_rows,
                       prev_lam) > lex_tol + 1e-3 * v:
        # One more pass, centred at the stage's exact LP optimum (:func:`stage_lp`; where it
        # finds none, the Python driver asks HiGHS).
        x_lp = np.empty(lo.shape[0] + caps.shape[0])
        if not stage_lp(Crows, lower_rows, groups, active, caps, stage_group, lo, hi, qdot, lp_steps, check_tol,
                        x_lp):
            return True, False, qdot, proven, polished, False
        python, ok, again, proven, polished = _stage_solve(
            Crows, lower_rows, groups, active, working, weights, caps, perf, x_lp[:lo.shape[0]].copy(), lo, hi,
            polished, rounds, guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol,
            guess_rounds, polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally)
        if python:
            return True, False, qdot, proven, polished, False
        if ok and level_violation(Crows, lower_rows, level_of_row, refine, again) < v:
            return False, True, again, proven, polished, True
    return False, True, qdot, proven, polished, False


@_jit
def lexicographic(Crows, lower_rows, level_of_row, working, qdot_perf, lo, hi, levels, body, defer, perf_weight,
                  relaxed_tol, lex_tol, ratio, passes, lp_steps, cap_table, beta_table, polished, rounds, guess, dual,
                  prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds,
                  steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally, out, per_level,
                  attempts):  # pragma: no cover - compiled
    """``filter._lexicographic`` on the kernel path, in one call (the Python driver is the
    reference, and takes over for a stage that needs ProxSuite, or an LP point :func:`stage_lp`
    does not find).

    Returns ``(outcome, stage, degraded, same_strict, proven, polished, count, worst)``: ``outcome``
    ``LEX_ANSWER`` (``out`` the answer, ``stage`` its index in ``LEX_STAGES``, ``degraded`` its
    status), ``LEX_NONE`` (``same_strict`` as the Python driver's), or ``LEX_PYTHON``: ``working``,
    the previous active set and ``tally`` are then as they were, and nothing else was written but
    ``attempts``. ``attempts[:count]`` are the stages tried, ``(kind, level)`` (``LEX_ATTEMPTS``);
    ``proven`` and ``polished`` the filter's ``_proven_infeasible`` and ``_last_polished`` after.
    With an answer, ``worst`` and ``per_level`` are :func:`violations` of it (what the filter's
    status and deltas need: one dispatch fewer a cycle); else ``worst`` is -inf and ``per_level``
    unwritten."""
    outcome, stage, degraded, same_strict, proven, polished, count = _lexicographic_stages(
        Crows, lower_rows, level_of_row, working, qdot_perf, lo, hi, levels, body, defer, perf_weight, relaxed_tol,
        lex_tol, ratio, passes, lp_steps, cap_table, beta_table, polished, rounds, guess, dual, prev_rows, prev_state,
        prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds, steps, vtol, dep_tol, rate_tol,
        grow_tol, check_tol, no_groups, tally, out, attempts)
    worst = -np.inf
    if outcome == LEX_ANSWER:
        worst = violations(Crows, lower_rows, level_of_row, body, out, per_level)
    return outcome, stage, degraded, same_strict, proven, polished, count, worst


@_jit
def _lexicographic_stages(Crows, lower_rows, level_of_row, working, qdot_perf, lo, hi, levels, body, defer,
                          perf_weight, relaxed_tol, lex_tol, ratio, passes, lp_steps, cap_table, beta_table, polished,
                          rounds, guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol,
                          guess_rounds, polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol,
                          no_groups, tally, out, attempts):  # pragma: no cover - compiled
    """:func:`lexicographic` without its answer's violations: the staged solves themselves."""
    rows_total = Crows.shape[0]
    working0 = working.copy()
    prev_rows0 = prev_rows.copy()
    prev_state0 = prev_state.copy()
    prev_lam0 = prev_lam.copy()
    tally0 = tally.copy()
    strict_groups = np.full(rows_total, -1, dtype=np.int64)
    all_rows = np.ones(rows_total, dtype=np.bool_)
    none = np.zeros(0)
    na = 0
    # Stage 0 (every row strict); its deferred solve is the same call (the guess-only first try
    # differs only where ProxSuite would be called, which hands the cycle back).
    python, solved, qdot, proven, polished = _stage_solve(
        Crows, lower_rows, strict_groups, all_rows, working, none, none, perf_weight, qdot_perf, lo, hi, polished,
        rounds, guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds,
        polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally)
    while True:  # one pass: ``break`` hands the cycle to the Python driver
        if python:
            break
        if solved:
            attempts[na, 0], attempts[na, 1] = _PRIMARY_SOLVED, 0
            out[:] = qdot
            return LEX_ANSWER, 0, False, False, proven, polished, na + 1
        deferred = defer and not proven
        attempts[na, 0], attempts[na, 1] = (_PRIMARY_DEFERRED if deferred else _PRIMARY_NOT_SOLVED), 0
        na += 1
        present = np.zeros(cap_table.shape[0], dtype=np.bool_)
        in_range = True
        for o in range(levels.shape[0]):
            lv = levels[o]
            if lv >= cap_table.shape[0]:
                in_range = False
            elif lv > 0:
                present[lv] = True
        if not in_range:
            break
        relaxed_levels = np.flatnonzero(present)
        # Nothing to relax: only the deferred strict stage below, then no answer (the weighted
        # primary would be the strict stage again).
        nothing = relaxed_levels.shape[0] == 0 or body == 0
        nrel = 0 if nothing else relaxed_levels.shape[0]
        fixed_level = np.empty(nrel, dtype=np.int64)  # in the order fixed (the Python driver's dict)
        fixed_delta = np.empty(nrel)
        nf = 0
        best = qdot
        have_best = partial = degraded = False
        reg = 1.0
        top = reg * ratio
        groups = np.empty(rows_total, dtype=np.int64)
        active = np.empty(rows_total, dtype=np.bool_)
        answered = False  # the deferred strict stage solved: its answer in ``qdot``
        for a in range(nrel):
            k = relaxed_levels[a]
            if have_best and level_violation(Crows, lower_rows, level_of_row, k, best) <= relaxed_tol:
                fixed_level[nf], fixed_delta[nf] = k, 0.0  # already kept: it stays strict
                nf += 1
                attempts[na, 0], attempts[na, 1] = _KEPT, k
                na += 1
                continue
            # The stage's levels (the fixed ones, then k) and its relaxed ones (not kept at 0).
            levels_in = np.empty(nf + 1, dtype=np.int64)
            relaxed = np.empty(nf + 1, dtype=np.int64)
            weights = np.empty(nf + 1)
            caps = np.empty(nf + 1)
            nr = 0
            for b in range(nf):
                levels_in[b] = fixed_level[b]
                if fixed_delta[b] != 0.0:
                    d = fixed_delta[b]
                    relaxed[nr], weights[nr], caps[nr] = fixed_level[b], reg, d + (lex_tol + 1e-3 * d)
                    nr += 1
            levels_in[nf] = k
            cap_k = cap_table[k]
            relaxed[nr], weights[nr], caps[nr] = k, top, cap_k
            nr += 1
            weights = weights[:nr].copy()
            caps = caps[:nr].copy()
            stage_layout(level_of_row, relaxed[:nr], levels_in, groups, active)
            python, solved, qdot, proven, polished, lp = _stage_run(
                Crows, lower_rows, level_of_row, groups, active, working, weights, caps, reg, qdot_perf, lo, hi, k,
                nr - 1, passes, lp_steps, relaxed_tol, lex_tol, polished, rounds, guess, dual, prev_rows, prev_state,
                prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds, steps, vtol, dep_tol,
                rate_tol, grow_tol, check_tol, no_groups, tally)
            if python:
                break
            if lp:
                attempts[na, 0], attempts[na, 1] = _LP, k
                na += 1
            if not solved and np.isfinite(cap_k):
                attempts[na, 0], attempts[na, 1] = _CAP_INFEASIBLE, k
                na += 1
                caps[nr - 1] = np.inf
                python, solved, qdot, proven, polished, lp = _stage_run(
                    Crows, lower_rows, level_of_row, groups, active, working, weights, caps, reg, qdot_perf, lo, hi,
                    k, nr - 1, passes, lp_steps, relaxed_tol, lex_tol, polished, rounds, guess, dual, prev_rows,
                    prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds, steps, vtol,
                    dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally)
                if python:
                    break
                if lp:
                    attempts[na, 0], attempts[na, 1] = _LP, k
                    na += 1
                degraded = degraded or solved
            if not solved:
                attempts[na, 0], attempts[na, 1] = _NOT_SOLVED, k
                na += 1
                same_strict = proven  # this stage's strict rows: the strict stage's too
                if deferred and not proven:
                    deferred = False
                    python, solved, qdot, proven, polished = _strict_stage(
                        Crows, lower_rows, strict_groups, all_rows, working, perf_weight, qdot_perf, lo, hi, polished,
                        rounds, guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol,
                        guess_rounds, polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups,
                        tally, attempts, na)
                    if python:
                        break
                    na += 1
                    if solved:
                        answered = True
                        break
                if not have_best:
                    return LEX_NONE, 0, False, same_strict, proven, polished, na
                partial = True
                break
            attempts[na, 0], attempts[na, 1] = _SOLVED, k
            na += 1
            best = qdot
            have_best = True
            v = level_violation(Crows, lower_rows, level_of_row, k, qdot)
            fixed_level[nf], fixed_delta[nf] = k, (v if v > relaxed_tol else 0.0)
            nf += 1
            if deferred and v > relaxed_tol and \
                    _bound(Crows, lower_rows, groups, weights, caps, reg, nr - 1, lo, hi, polished, prev_rows,
                           prev_lam) > relaxed_tol:
                # Every velocity of the box that keeps the stage's strict rows breaks a row of
                # level k (weak duality): the strict stage is infeasible, its solve not needed.
                deferred = False
        if python:
            break
        if answered:
            out[:] = qdot
            return LEX_ANSWER, 0, False, False, proven, polished, na
        if deferred:
            python, solved, qdot, proven, polished = _strict_stage(
                Crows, lower_rows, strict_groups, all_rows, working, perf_weight, qdot_perf, lo, hi, polished, rounds,
                guess, dual, prev_rows, prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds,
                polish_rounds, steps, vtol, dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally, attempts, na)
            if python:
                break
            na += 1
            if solved:
                out[:] = qdot
                return LEX_ANSWER, 0, False, False, proven, polished, na
        if nothing:
            return LEX_NONE, 0, False, True, proven, polished, na
        if not partial:
            # Tracking: the levels kept at 0 strict, the others capped at delta* + tol.
            relaxed = np.empty(nf, dtype=np.int64)
            weights = np.empty(nf)
            caps = np.empty(nf)
            nr = 0
            for b in range(nf):
                if fixed_delta[b] != 0.0:
                    d = fixed_delta[b]
                    relaxed[nr], weights[nr], caps[nr] = fixed_level[b], beta_table[fixed_level[b]], \
                        d + (lex_tol + 1e-3 * d)
                    nr += 1
            weights = weights[:nr].copy()
            caps = caps[:nr].copy()
            stage_layout(level_of_row, relaxed[:nr], fixed_level[:nf], groups, active)
            python, solved, qdot, proven, polished, _ = _stage_run(
                Crows, lower_rows, level_of_row, groups, active, working, weights, caps, perf_weight, qdot_perf, lo,
                hi, -1, -1, passes, lp_steps, relaxed_tol, lex_tol, polished, rounds, guess, dual, prev_rows,
                prev_state, prev_lam, ptol, dtol, pivot_tol, active_tol, guess_rounds, polish_rounds, steps, vtol,
                dep_tol, rate_tol, grow_tol, check_tol, no_groups, tally)
            if python:
                break
            if solved:
                attempts[na, 0], attempts[na, 1] = _TRACKING_SOLVED, 0
                best = qdot
            else:
                attempts[na, 0], attempts[na, 1] = _TRACKING_NOT_SOLVED, 0
                partial = True
            na += 1
        out[:] = best
        return LEX_ANSWER, 2 if partial else 1, partial or degraded, False, proven, polished, na
    # The Python driver's turn: undo what this call wrote.
    working[:] = working0
    prev_rows[:] = prev_rows0
    prev_state[:] = prev_state0
    prev_lam[:] = prev_lam0
    tally[:] = tally0
    return LEX_PYTHON, 0, False, False, False, False, 0


@_jit
def most_imminent(h, normal, velocities, candidates):  # pragma: no cover - compiled
    """``filter.HierarchicalCBFFilter._most_imminent`` (its NumPy code is the reference): the
    candidate obstacle with the smallest time to contact, then the smallest h, then the lowest
    position in ``candidates``."""
    best, best_t, best_h = -1, np.inf, np.inf
    for a in range(candidates.shape[0]):
        o = candidates[a]
        t_min, h_min = np.inf, np.inf
        for j in range(h.shape[1]):
            hv = h[o, j]
            closing = normal[o, j, 0] * velocities[o, 0] + normal[o, j, 1] * velocities[o, 1] + \
                normal[o, j, 2] * velocities[o, 2]
            t = 0.0 if hv <= 0.0 else (hv / closing if closing > 1e-9 else np.inf)
            if t < t_min:
                t_min = t
            if hv < h_min:
                h_min = hv
        if best < 0 or t_min < best_t or (t_min == best_t and h_min < best_h):
            best, best_t, best_h = o, t_min, h_min
    return best


@_jit
def violations(C, lower, level_of_row, body, qdot, per_level):  # pragma: no cover - compiled
    """An answer's largest ``lower_i - C_i qdot`` over every row (-inf without rows), and
    ``per_level[lv]`` the largest ``max(0, lower_i - C_i qdot)`` over the first ``body`` rows (the
    body rows) of level ``lv`` (``filter._violations``; its NumPy code is the reference)."""
    n = qdot.shape[0]
    worst = -np.inf
    for lv in range(per_level.shape[0]):
        per_level[lv] = 0.0
    for i in range(C.shape[0]):
        s = 0.0
        for j in range(n):
            s += C[i, j] * qdot[j]
        s = lower[i] - s
        if s > worst:
            worst = s
        if i < body:
            lv = level_of_row[i]
            if 0 <= lv < per_level.shape[0] and s > per_level[lv]:  # (levels are 0..MAX_LEVEL: never out)
                per_level[lv] = s
    return worst


@_jit
def level_violation(C, lower, level_of_row, level, qdot):  # pragma: no cover - compiled
    """``max(0, max_i lower_i - C_i qdot)`` over the rows of ``level`` with a finite bound
    (``filter._lexicographic_python``'s ``violation``; its NumPy code is the reference)."""
    n = qdot.shape[0]
    worst = 0.0
    for i in range(C.shape[0]):
        if level_of_row[i] != level or not np.isfinite(lower[i]):
            continue
        s = lower[i]
        for j in range(n):
            s -= C[i, j] * qdot[j]
        if s > worst:
            worst = s
    return worst


@_jit
def stage_layout(level_of_row, relaxed, levels_in, groups, active):  # pragma: no cover - compiled
    """A lexicographic stage's rows (``filter._lexicographic_python``'s ``problem_for``; its NumPy code is
    the reference): ``groups`` the relaxation group of each row (the index of its level in
    ``relaxed``; -1 strict: the environment, level 0 and kept levels), ``active`` the rows taking
    part (the environment, level 0 and ``levels_in``)."""
    for i in range(level_of_row.shape[0]):
        lv = level_of_row[i]
        g = -1
        for a in range(relaxed.shape[0]):
            if relaxed[a] == lv:
                g = a
        groups[i] = g
        take = lv <= 0
        for a in range(levels_in.shape[0]):
            if levels_in[a] == lv:
                take = True
        active[i] = take


@_jit
def fast_check(C, lower, actuated, qdot_perf, lo, hi, q_clip, working):  # pragma: no cover - compiled
    """The filter's first pass (``filter._solve``; its NumPy code is the reference): unactuated
    rows' bounds set to -inf in place (counting the violated ones), ``q_clip = clip(qdot_perf,
    lo, hi)``, ``working`` the rows it violates. Returns ``(violated unactuated rows, any row
    violated)``."""
    n = q_clip.shape[0]
    for j in range(n):
        q_clip[j] = min(max(qdot_perf[j], lo[j]), hi[j])
    unactuated = 0
    violated = False
    for i in range(C.shape[0]):
        if not actuated[i]:
            if lower[i] > 0.0:
                unactuated += 1
            lower[i] = -np.inf
        s = 0.0
        for j in range(n):
            s += C[i, j] * q_clip[j]
        working[i] = s < lower[i]
        violated = violated or working[i]
    return unactuated, violated


@_jit
def _static_rows(rows, n):  # pragma: no cover - compiled
    """A static obstacle kernel's outputs: ``C``, ``lower``, ``h``, the owner and actuation per row."""
    return (np.empty((rows, n)), np.empty(rows), np.empty(rows), np.empty(rows, dtype=np.int64),
            np.empty(rows, dtype=np.bool_))


@_jit
def _material_row(C, r, j, x, y, z, nx, ny, nz, A, Jc, Jw):  # pragma: no cover - compiled
    """Row ``r`` of a static obstacle: ``C[r] = n^T J_c + ((x - a) x n)^T J_w`` for the material
    point ``x`` of primitive ``j`` (``environment._rows_at``); True if a joint moves it."""
    lx, ly, lz = x - A[j, 0], y - A[j, 1], z - A[j, 2]
    cx, cy, cz = ly * nz - lz * ny, lz * nx - lx * nz, lx * ny - ly * nx
    norm1 = 0.0
    for c in range(Jc.shape[2]):
        val = (nx * Jc[j, 0, c] + ny * Jc[j, 1, c] + nz * Jc[j, 2, c]) \
            + (cx * Jw[j, 0, c] + cy * Jw[j, 1, c] + cz * Jw[j, 2, c])
        C[r, c] = val
        norm1 += abs(val)
    return norm1 > _UNACTUATED


@_jit
def core_vertex_count(kind):  # pragma: no cover - compiled
    """The primitives' core vertices (a sphere's centre, a capsule's two ends, a box's 8 corners),
    the rows one static plane gives (:func:`environment_planes`; ``step_rows`` and
    ``services.safety.fused`` size their buffers by it)."""
    per = 0
    for j in range(kind.shape[0]):
        per += 2 if kind[j] == 1 else (8 if kind[j] == 2 else 1)
    return per


@_jit
def environment_planes(kind, A, B, R, Jc, Jw, axes, half, normals, offsets, gamma, eps):  # pragma: no cover
    """The static planes' rows (``services.safety.environment.Environment.rows``, whose NumPy code
    is the reference): per plane ``i`` (unit normal ``n``, offset ``d``), one row per core vertex
    ``x`` of each primitive in order (a sphere's centre; a capsule's ends ``a``, ``b``; a box's 8
    corners ``a + sum_k s_k half_k axes_k``, ``s`` in (-1, 1)^3 with the last sign fastest):
    ``h = n . x - d - R - eps`` (``R`` 0 for a box), ``C = n^T J_c + ((x - a) x n)^T J_w``,
    ``lower = -gamma h``. Returns ``(C, lower, h, plane of each row, actuated)``."""
    m = A.shape[0]
    n = Jc.shape[2]
    per = core_vertex_count(kind)
    planes = normals.shape[0]
    rows = planes * per
    C, lower, h, owner, actuated = _static_rows(rows, n)
    X = np.empty((per, 3))
    src = np.empty(per, dtype=np.int64)
    rad = np.empty(per)
    v = 0
    for j in range(m):
        if kind[j] == 1:  # capsule: both ends
            for c in range(3):
                X[v, c] = A[j, c]
                X[v + 1, c] = B[j, c]
            src[v] = src[v + 1] = j
            rad[v] = rad[v + 1] = R[j]
            v += 2
        elif kind[j] == 2:  # box: its corners (``_core_vertices``: (corners * half) @ axes)
            for sx in (-1.0, 1.0):
                for sy in (-1.0, 1.0):
                    for sz in (-1.0, 1.0):
                        lx, ly, lz = sx * half[j, 0], sy * half[j, 1], sz * half[j, 2]
                        for c in range(3):
                            X[v, c] = A[j, c] + (lx * axes[j, 0, c] + ly * axes[j, 1, c] + lz * axes[j, 2, c])
                        src[v] = j
                        rad[v] = 0.0
                        v += 1
        else:
            for c in range(3):
                X[v, c] = A[j, c]
            src[v] = j
            rad[v] = R[j]
            v += 1
    r = 0
    for i in range(planes):
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        for v in range(per):
            j = src[v]
            x, y, z = X[v, 0], X[v, 1], X[v, 2]
            hv = (x * nx + y * ny + z * nz) - offsets[i] - rad[v] - eps
            h[r] = hv
            lower[r] = -gamma * hv
            owner[r] = i
            actuated[r] = _material_row(C, r, j, x, y, z, nx, ny, nz, A, Jc, Jw)
            r += 1
    return C, lower, h, owner, actuated


@_jit
def _box_closest(x, y, z, center, half, box_axes, out):  # pragma: no cover - compiled
    """``environment._box_closest`` for one point: writes the closest box point to ``out`` and
    returns the signed distance (negative inside: minus the gap to the nearest face)."""
    px, py, pz = x - center[0], y - center[1], z - center[2]
    l0 = px * box_axes[0, 0] + py * box_axes[0, 1] + pz * box_axes[0, 2]
    l1 = px * box_axes[1, 0] + py * box_axes[1, 1] + pz * box_axes[1, 2]
    l2 = px * box_axes[2, 0] + py * box_axes[2, 1] + pz * box_axes[2, 2]
    e0, e1, e2 = half[0], half[1], half[2]
    inside = abs(l0) < e0 and abs(l1) < e1 and abs(l2) < e2
    gap = 0.0
    if inside:  # the nearest face (first of equals), the point projected onto it
        g0, g1, g2 = e0 - abs(l0), e1 - abs(l1), e2 - abs(l2)
        face, gap = 0, g0
        if g1 < gap:
            face, gap = 1, g1
        if g2 < gap:
            face, gap = 2, g2
        if face == 0:
            l0 = (1.0 if l0 + (1.0 if l0 == 0.0 else 0.0) > 0.0 else -1.0) * e0
        elif face == 1:
            l1 = (1.0 if l1 + (1.0 if l1 == 0.0 else 0.0) > 0.0 else -1.0) * e1
        else:
            l2 = (1.0 if l2 + (1.0 if l2 == 0.0 else 0.0) > 0.0 else -1.0) * e2
    else:
        l0 = min(max(l0, -e0), e0)
        l1 = min(max(l1, -e1), e1)
        l2 = min(max(l2, -e2), e2)
    for c in range(3):
        out[c] = center[c] + (l0 * box_axes[0, c] + l1 * box_axes[1, c] + l2 * box_axes[2, c])
    if inside:
        return -gap
    dx, dy, dz = x - out[0], y - out[1], z - out[2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@_jit
def environment_boxes(kind, A, B, R, Jc, Jw, axes, half, centers, halves, box_axes, gamma, eps, first_owner,
                      iterations, inv_phi):  # pragma: no cover - compiled
    """The static boxes' rows (``services.safety.environment.Environment.rows``, whose NumPy code
    is the reference): per box, one row per primitive, its core a segment (a robot box: the
    capsule that encloses it, along its longest half extent); the witness ``w`` on it minimising
    the signed distance to the box (golden-section search of ``iterations`` steps, then the
    better of it and the two ends), ``q`` the box point closest to ``w``, ``h = d - R - eps``,
    ``n = (w - q) / |w - q|`` (the nearest face's normal when ``w`` is on the surface; negated
    inside), ``C = n^T J_c + ((w - a) x n)^T J_w``, ``lower = -gamma h``. Returns ``(C, lower, h,
    owner = first_owner + box, actuated)``."""
    m = A.shape[0]
    n = Jc.shape[2]
    boxes = centers.shape[0]
    sa = np.empty((m, 3))
    sb = np.empty((m, 3))
    sr = np.empty(m)
    for j in range(m):  # environment._core_segments
        if kind[j] == 2:
            k = 0
            for c in range(1, 3):
                if half[j, c] > half[j, k]:
                    k = c
            r2 = 0.0
            for c in range(3):
                if c != k:
                    r2 += half[j, c] * half[j, c]
            sr[j] = np.sqrt(r2)
            for c in range(3):
                sa[j, c] = A[j, c] - half[j, k] * axes[j, k, c]
                sb[j, c] = A[j, c] + half[j, k] * axes[j, k, c]
        else:
            sr[j] = R[j]
            for c in range(3):
                sa[j, c] = A[j, c]
                sb[j, c] = B[j, c]
    rows = boxes * m
    C, lower, h, owner, actuated = _static_rows(rows, n)
    q = np.empty(3)
    for i in range(boxes):
        ctr, hx, ax = centers[i], halves[i], box_axes[i]
        for j in range(m):
            a0, a1, a2 = sa[j, 0], sa[j, 1], sa[j, 2]
            s0, s1, s2 = sb[j, 0] - a0, sb[j, 1] - a1, sb[j, 2] - a2
            lo, hi = 0.0, 1.0
            x1 = hi - inv_phi * (hi - lo)
            x2 = lo + inv_phi * (hi - lo)
            f1 = _box_closest(a0 + x1 * s0, a1 + x1 * s1, a2 + x1 * s2, ctr, hx, ax, q)
            f2 = _box_closest(a0 + x2 * s0, a1 + x2 * s1, a2 + x2 * s2, ctr, hx, ax, q)
            for _ in range(iterations):
                # The point kept is the other's old point, so its value is known (the reference
                # evaluates both again: the same numbers, twice the work).
                if f1 < f2:
                    hi = x2
                    x1, x2, f2 = hi - inv_phi * (hi - lo), x1, f1
                    f1 = _box_closest(a0 + x1 * s0, a1 + x1 * s1, a2 + x1 * s2, ctr, hx, ax, q)
                else:
                    lo = x1
                    x1, x2, f1 = x2, lo + inv_phi * (hi - lo), f2
                    f2 = _box_closest(a0 + x2 * s0, a1 + x2 * s1, a2 + x2 * s2, ctr, hx, ax, q)
            mid = 0.5 * (lo + hi)
            best, sbest = _box_closest(a0, a1, a2, ctr, hx, ax, q), 0.0  # the ends too (first minimum wins)
            v = _box_closest(a0 + mid * s0, a1 + mid * s1, a2 + mid * s2, ctr, hx, ax, q)
            if v < best:
                best, sbest = v, mid
            v = _box_closest(a0 + s0, a1 + s1, a2 + s2, ctr, hx, ax, q)
            if v < best:
                best, sbest = v, 1.0
            wx, wy, wz = a0 + sbest * s0, a1 + sbest * s1, a2 + sbest * s2
            d = _box_closest(wx, wy, wz, ctr, hx, ax, q)
            r = i * m + j
            hv = d - sr[j] - eps
            h[r] = hv
            lower[r] = -gamma * hv
            owner[r] = first_owner + i
            dx, dy, dz = wx - q[0], wy - q[1], wz - q[2]
            norm = np.sqrt(dx * dx + dy * dy + dz * dz)
            if norm > 1e-12:
                nx, ny, nz = dx / norm, dy / norm, dz / norm
            else:  # on the surface: the nearest face's outward normal (environment._face_normal)
                face = 0
                gap = 0.0
                sign = 1.0
                for k in range(3):
                    lk = (wx - ctr[0]) * ax[k, 0] + (wy - ctr[1]) * ax[k, 1] + (wz - ctr[2]) * ax[k, 2]
                    g = hx[k] - abs(lk)
                    if k == 0 or g < gap:
                        gap, face = g, k
                        sign = 1.0 if lk >= 0.0 else -1.0
                nx, ny, nz = ax[face, 0] * sign, ax[face, 1] * sign, ax[face, 2] * sign
            if d < 0:
                nx, ny, nz = -nx, -ny, -nz
            actuated[r] = _material_row(C, r, j, wx, wy, wz, nx, ny, nz, A, Jc, Jw)
    return C, lower, h, owner, actuated


@_jit
def min_per_owner(h, owner):  # pragma: no cover - compiled
    """Each owner's smallest ``h`` (``filter._finish``'s per static obstacle ``h``): the owners
    that have rows, ascending (``np.unique``), and their minima. Owners are small indices >= 0."""
    top = -1
    for r in range(owner.shape[0]):
        top = max(top, owner[r])
    lowest = np.full(top + 1, np.inf)
    seen = np.zeros(top + 1, dtype=np.bool_)
    for r in range(owner.shape[0]):
        o = owner[r]
        seen[o] = True
        if h[r] < lowest[o]:
            lowest[o] = h[r]
    count = 0
    for o in range(top + 1):
        count += seen[o]
    owners = np.empty(count, dtype=np.int64)
    mins = np.empty(count)
    c = 0
    for o in range(top + 1):
        if seen[o]:
            owners[c] = o
            mins[c] = lowest[o]
            c += 1
    return owners, mins


@_jit
def step_rows(q, qdot_perf, dq, window, dt, P, V, Ro, gamma, aware, any_aware, eps, fraction, j_max, gamma_q,
              plane_normals, plane_offsets, box_centers, box_halves, box_axes, golden_iterations, inv_phi, env_gamma,
              lo_out, hi_out, C_out, lower_out, h_out, dist_out, normal_out, actuated_out, q_clip_out, working_out,
              env_h_out, env_owner_out,
              parents, placements, joint_axes, idx_v, out_ids, body, offsets, mask, sphere_only, axes_body, eye,
              kind, radius, half, zero_jw, q_min, q_max, v_max, a_max, rate_limits, rl_lower, rl_upper, rl_offset,
              rl_gain):  # pragma: no cover - compiled
    """One safety step up to the fast check, as ``SafetyStep`` runs it call by call:
    ``RobotModel.compute`` (``chain``, ``points``, ``angular``, ``box_axes``), ``velocity_bounds``,
    ``step.acceleration_window`` when ``window`` (``dq`` and ``dt`` given), ``rows``, ``braking``
    (with ``dq``, zero when not ``window`` and not given: the caller passes zeros) when
    ``any_aware``, the static obstacles' rows (:func:`environment_planes`, :func:`environment_boxes`:
    after the body rows, as ``filter._solve`` appends ``Environment.rows``), ``fast_check`` over
    all. Writes ``lo, hi, C, lower, h, dist, normal, actuated, q_clip, working, env_h, env_owner``
    into the ``*_out`` arrays (``C``, ``lower``, ``actuated``, ``working``: body rows, then the
    planes', then the boxes'; the caller's buffers, as returning a dozen new arrays would cost
    ~5 us of boxing a call) and returns ``(ok, unactuated, violated)``. ``ok`` is False when ``q``,
    ``qdot_perf`` or ``dq`` is not finite, or the geometry or the box is not, or an output's shape is
    not the cycle's (the caller then takes the separate calls, whose checks name what is wrong;
    the outputs are then unspecified). The arguments after ``env_owner_out`` are
    ``RobotModel.kernel_constants()``."""
    n = q.shape[0]
    m = axes_body.shape[0]
    ok = _finite(q) and _finite(qdot_perf) and _finite(dq)
    H, J = _chain(q, parents, placements, joint_axes, idx_v, out_ids)
    p, Jp = _points(H, body, offsets, J, mask)
    A = p[:m]
    B = p[m:2 * m]
    Jc = Jp[:m]
    if sphere_only:
        Jw = zero_jw
        axes = eye
    else:
        Jw = _angular(J, mask[:m])
        axes = _box_axes(axes_body, H, body)
    ok = ok and geometry_finite(A, B, Jc, Jw, radius)
    lo, hi = _velocity_bounds(q, q_min, q_max, v_max, gamma_q, rate_limits, rl_lower, rl_upper, rl_offset, rl_gain)
    if window:  # step.acceleration_window, element by element
        for i in range(n):
            wlo = dq[i] - a_max[i] * dt
            whi = dq[i] + a_max[i] * dt
            new_lo = max(lo[i], wlo)
            new_hi = min(hi[i], whi)
            if whi < lo[i]:
                new_lo = whi
                new_hi = whi
            elif wlo > hi[i]:
                new_lo = wlo
                new_hi = wlo
            lo[i] = new_lo
            hi[i] = new_hi
    ok = ok and vectors_ok(qdot_perf, lo, hi)
    # The outputs' shapes, checked before any write (numba checks no bounds): the body rows, then
    # the planes' (one per core vertex, as environment_planes counts them), then the boxes' (one
    # per primitive).
    k = P.shape[0]
    body = k * m
    npl = plane_normals.shape[0] * core_vertex_count(kind)
    nbx = box_centers.shape[0] * m
    total = body + npl + nbx
    if not (lo_out.shape[0] == n and hi_out.shape[0] == n and q_clip_out.shape[0] == n
            and C_out.shape[0] == total and C_out.shape[1] == n and lower_out.shape[0] == total
            and actuated_out.shape[0] == total and working_out.shape[0] == total
            and h_out.shape[0] == k and h_out.shape[1] == m and dist_out.shape[0] == k and dist_out.shape[1] == m
            and normal_out.shape[0] == k and normal_out.shape[1] == m and normal_out.shape[2] == 3
            and env_h_out.shape[0] == npl + nbx and env_owner_out.shape[0] == npl + nbx):
        return False, 0, False
    lo_out[:] = lo
    hi_out[:] = hi
    C, lower, actuated = C_out[:body], lower_out[:body], actuated_out[:body]
    rows_into(kind, A, B, radius, Jc, Jw, axes, half, P, V, Ro, gamma, eps, sphere_only, C, lower, h_out, dist_out,
              normal_out, actuated)
    if any_aware:
        braking(C, lower, normal_out, V, dq, a_max, j_max, v_max, fraction, actuated, aware, gamma)
    Cp, lp, hp, op, ap = environment_planes(kind, A, B, radius, Jc, Jw, axes, half, plane_normals, plane_offsets,
                                            env_gamma, eps)
    Cb, lb, hb, ob, ab = environment_boxes(kind, A, B, radius, Jc, Jw, axes, half, box_centers, box_halves, box_axes,
                                           env_gamma, eps, plane_normals.shape[0], golden_iterations, inv_phi)
    # Planes, then boxes, after the body rows (Environment.rows, filter._solve).
    C_out[body:body + npl] = Cp
    C_out[body + npl:] = Cb
    lower_out[body:body + npl] = lp
    lower_out[body + npl:] = lb
    actuated_out[body:body + npl] = ap
    actuated_out[body + npl:] = ab
    env_h_out[:npl] = hp
    env_h_out[npl:] = hb
    env_owner_out[:npl] = op
    env_owner_out[npl:] = ob
    unactuated, violated = fast_check(C_out, lower_out, actuated_out, qdot_perf, lo_out, hi_out, q_clip_out,
                                      working_out)
    return ok, unactuated, violated


@_jit
def separation(P, V, R, T, vh, out_p, out_r, out_m):  # pragma: no cover - compiled
    """``separation.separate`` (its NumPy code is the reference, same operations in the same
    order: the same numbers bit for bit) into ``out_p`` (k, 3), ``out_r`` and ``out_m`` (k,), for
    per-part reaction times ``T`` and approach speeds ``vh``. Returns True when every output is
    finite and every radius >= 0 (what ``barrier.SphereObstacles`` checks of them)."""
    ok = True
    for i in range(P.shape[0]):
        t = T[i]
        if t < 0.0:  # np.maximum(T, 0) (NaN stays NaN, as there)
            t = 0.0
        v = vh[i]
        norm = np.sqrt(V[i, 0] * V[i, 0] + V[i, 1] * V[i, 1] + V[i, 2] * V[i, 2])
        scale = v / norm if norm > v else 1.0
        m = v * t
        for a in range(3):
            x = P[i, a] + (V[i, a] * scale) * t
            out_p[i, a] = x
            if not np.isfinite(x):
                ok = False
        r = R[i] + m
        out_r[i] = r
        out_m[i] = m
        if not (np.isfinite(r) and r >= 0.0 and np.isfinite(m)):
            ok = False
    return ok
