"""Goldfarb-Idnani's dual active-set method for the filter's scaled QPs (the NumPy reference).

Every QP ``filter._solve_qp`` poses has, after its scaling (``services.safety.polish``)::

    min_x  x^T x + g^T x    s.t.  n_c^T x >= b_c   for every constraint c

with the constraints ``C_i x >= l_i`` (rows ``i < k`` with a finite bound) and the box written as
``x_j >= lo_j`` (normal ``e_j``) and ``-x_j >= -hi_j`` (normal ``-e_j``; infinite bounds left
out). The Hessian is ``2 I``, so the unconstrained minimum ``x = -g / 2`` is the start.

The method (Goldfarb & Idnani 1983, "A numerically stable dual method for solving strictly
convex quadratic programs") keeps a set ``A`` of linearly independent constraints held as
equalities and its multipliers ``u >= 0``; ``x`` is always the optimum of the QP restricted to
``A``. Each step takes the most violated constraint ``p`` (``s_p = n_p^T x - b_p < 0``) and
moves along

    z = (I - Q Q^T) n_p / 2           (primal: keeps every constraint of A tight)
    r = R^{-1} Q^T n_p                (dual: how the multipliers of A change)

with ``N_A = Q R`` (``Q`` orthonormal columns, kept by Gram-Schmidt twice). The full step
``t2 = -s_p / (z^T n_p)`` makes ``p`` tight; the partial step ``t1 = min u_a / r_a`` over
``r_a > 0`` is where a multiplier of ``A`` reaches 0. ``x += t z, u -= t r, u_p += t`` with
``t = min(t1, t2)``: at ``t2`` the constraint ``p`` joins ``A``; at ``t1`` the constraint whose
multiplier vanished leaves it and the step goes on towards ``p``. When ``n_p`` depends on ``A``
(``z = 0``) only the dual step is possible; if no ``r_a`` is positive then ``n_p = N_A r`` with
``r <= 0`` and ``s_p < 0`` at a point where ``A`` holds with equality, so

    y = (1 on p, -r on A) >= 0,   sum_c y_c n_c = 0,   sum_c y_c b_c = -s_p > 0

is a Farkas certificate: **no ``x`` satisfies the constraints** (status ``INFEASIBLE``). When no
constraint is violated (by more than ``VIOLATION_TOLERANCE``), ``x`` is the optimum (status
``OPTIMAL``). The dual objective grows with every step, so no set repeats: the method ends in
finitely many steps (at most ``STEPS`` are taken here; status ``UNDECIDED`` past them).

Neither answer is taken on trust (``filter._solve_qp``): the optimum's active set goes through
``polish.polish``, whose KKT test decides, and the certificate's rows through the filter's exact
Farkas test (``_certified_infeasible``), which also demands that the strict rows stay infeasible
within the check tolerance. Only what passes replaces a ProxSuite solve; anything else is solved
by ProxSuite as before. On the bench's QPs that no guessed active set answers (the staged solves,
ProxSuite's slowest: 15-25 outer iterations each), every one was answered or proven infeasible
this way in 9-15 steps (median).

**Warm start.** Any set ``A`` of independent constraints whose equality-constrained optimum has
multipliers ``u >= 0`` is a valid start: ``x`` is then the optimum of the QP restricted to ``A``,
which is all the method assumes. With ``N_A^T = Q R``, that optimum is

    R^T R u = 2 b_A + N_A g,        x = (N_A^T u - g) / 2

(``2 x + g = N_A^T u`` and ``N_A x = b_A``). ``solve(..., warm=True)`` starts from the set that
``z`` marks on entry (``polish``'s layout: rows with ``z_i < 0``, box entries by the sign of theirs),
in the order of the constraints, leaving out a constraint that depends on the ones before it. If
a multiplier is negative (below ``-START_TOLERANCE`` times the largest) the start is not dual
feasible and the method starts cold, from ``x = -g / 2``; a smaller negative one is 0. The filter
starts warm in a working-set round after the first: the QP is the previous round's with rows
added, whose optimum's active set (the cycle's polished set, ``polish.previous_multipliers``) is
such a start, and only the added rows (and what they displace) are left to do. The answer is the
same optimum, checked the same way.

``services.safety.kernels.dual_active_set`` is the compiled version the filter runs (the same
steps; tests/unit/test_dual_active_set.py compares them).
"""

from __future__ import annotations

import numpy as np

#: A constraint violated by no more than this (scaled units: unit normals, Hessian 2 I) holds;
#: a tenth of the KKT test's primal tolerance (``polish.PRIMAL_TOLERANCE``).
VIOLATION_TOLERANCE = 1e-10
#: ``n_p`` depends on the active constraints when its squared distance to their span is below
#: this (relative to ``|n_p|^2``): the polish's pivot rule (``polish.PIVOT_TOLERANCE``).
DEPENDENT_TOLERANCE = 1e-10
#: A multiplier's rate of change ``r_a`` above this bounds the partial step.
RATE_TOLERANCE = 1e-14
#: Steps (primal or dual) before the method gives up (ProxSuite then solves the QP). The bench's
#: QPs took at most 42.
STEPS = 100
#: A warm start's multiplier below ``-START_TOLERANCE * max(1, max |u|)`` makes it not dual
#: feasible (cold start); one between that and 0 is taken as 0 (rounding of a zero multiplier).
START_TOLERANCE = 1e-9

UNDECIDED, OPTIMAL, INFEASIBLE = 0, 1, 2


def _constraints(C: np.ndarray, lower: np.ndarray, k: int, l_box: np.ndarray, u_box: np.ndarray):
    """``(normals, bounds, slot, sign)`` of every constraint: ``slot`` is its entry in the
    multipliers' layout (``polish``: rows, then the box), ``sign`` the sign of that entry when the
    constraint is active (ProxSuite's convention: rows and lower bounds negative)."""
    nv = l_box.shape[0]
    bucket = C.shape[0]
    eye = np.eye(nv)
    rows = [i for i in range(k) if np.isfinite(lower[i])]
    lows = [j for j in range(nv) if np.isfinite(l_box[j])]
    highs = [j for j in range(nv) if np.isfinite(u_box[j])]
    normals = np.vstack([C[rows].reshape(-1, nv), eye[lows].reshape(-1, nv), -eye[highs].reshape(-1, nv)])
    bounds = np.concatenate([lower[rows], l_box[lows], -u_box[highs]])
    slot = np.array(rows + [bucket + j for j in lows] + [bucket + j for j in highs], dtype=np.int64)
    sign = np.array([-1.0] * (len(rows) + len(lows)) + [1.0] * len(highs))
    return normals, bounds, slot, sign


def _orthogonalise(Q: np.ndarray, R: np.ndarray, a: int, v: np.ndarray) -> None:
    """Column ``a`` of ``N_A = Q R`` from its normal ``v`` (Gram-Schmidt against the columns
    before it, twice: the second pass removes what rounding left of the first)."""
    v = v.copy()
    R[:, a] = 0.0
    for _ in range(2):
        c = Q[:, :a].T @ v
        v -= Q[:, :a] @ c
        R[:a, a] += c
    norm = np.sqrt(v @ v)
    R[a, a] = norm
    Q[:, a] = v / norm


def _warm_start(normals: np.ndarray, bounds: np.ndarray, slot: np.ndarray, sign: np.ndarray, g: np.ndarray,
                z: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, list[int], list[float]] | None:
    """``(x, act, u)`` of the start ``z`` marks (module doc, "Warm start"), ``Q`` / ``R`` its
    factor, or None when it is not dual feasible (``Q`` / ``R`` then to be reset)."""
    nv = g.shape[0]
    act: list[int] = []
    for c in range(bounds.shape[0]):
        if z[slot[c]] * sign[c] <= 0.0:
            continue
        q = len(act)
        v = normals[c]
        w = v - Q[:, :q] @ (Q[:, :q].T @ v)
        w -= Q[:, :q] @ (Q[:, :q].T @ w)
        if q >= nv or float(w @ w) <= DEPENDENT_TOLERANCE * float(v @ v):
            continue  # depends on the constraints before it
        _orthogonalise(Q, R, q, v)
        act.append(c)
    q = len(act)
    if q == 0:
        return None
    NA = normals[act]
    rhs = 2.0 * bounds[act] + NA @ g
    y = np.zeros(q)
    for a in range(q):  # R^T y = rhs
        y[a] = (rhs[a] - R[:a, a] @ y[:a]) / R[a, a]
    u = np.zeros(q)
    for a in range(q - 1, -1, -1):  # R u = y
        u[a] = (y[a] - R[a, a + 1:q] @ u[a + 1:]) / R[a, a]
    if u.min() < -START_TOLERANCE * max(1.0, float(np.abs(u).max())):
        return None
    x = (NA.T @ u - g) / 2.0
    return x, act, [max(float(m), 0.0) for m in u]


def solve(C: np.ndarray, lower: np.ndarray, k: int, l_box: np.ndarray, u_box: np.ndarray, g: np.ndarray,
          z: np.ndarray, steps: int = STEPS, warm: bool = False) -> int:
    """Run the dual active-set method on the QP of ``polish.polish``'s layout (rows ``0..k-1`` of
    ``C`` / ``lower``, the box ``l_box`` / ``u_box``, the linear term ``g``); with ``warm``, from
    the set ``z`` marks on entry where it is dual feasible (module doc, "Warm start").

    Returns ``OPTIMAL`` (``z``, of size ``C.shape[0] + nv``, holds the optimum's multipliers in
    ProxSuite's layout and sign convention: the active set for ``polish.polish``),
    ``INFEASIBLE`` (``z``'s row entries hold ``-y`` of the Farkas certificate, its box entries 0)
    or ``UNDECIDED`` (past ``steps``; ``z`` undefined)."""
    nv = g.shape[0]
    bucket = C.shape[0]
    normals, bounds, slot, sign = _constraints(C, lower, k, l_box, u_box)
    x = -0.5 * g
    act: list[int] = []  # the active constraints, in the order of Q's columns
    u: list[float] = []  # their multipliers
    Q = np.zeros((nv, nv))
    R = np.zeros((nv, nv))
    if warm:
        start = _warm_start(normals, bounds, slot, sign, g, z, Q, R)
        if start is None:
            Q[:] = 0.0
            R[:] = 0.0
        else:
            x, act, u = start
    taken = 0
    while True:
        s = normals @ x - bounds
        s[act] = np.inf
        if s.size == 0 or s.min() >= -VIOLATION_TOLERANCE:
            z[:] = 0.0
            for c, m in zip(act, u):
                z[slot[c]] = sign[c] * m
            return OPTIMAL
        p = int(np.argmin(s))
        n_p = normals[p]
        s_p = float(s[p])
        u_p = 0.0
        while True:
            taken += 1
            if taken > steps:
                return UNDECIDED
            q = len(act)
            d = Q[:, :q].T @ n_p
            direction = n_p - Q[:, :q] @ d
            direction -= Q[:, :q] @ (Q[:, :q].T @ direction)
            r = np.zeros(q)
            for a in range(q - 1, -1, -1):  # R r = d
                r[a] = (d[a] - R[a, a + 1:q] @ r[a + 1:]) / R[a, a]
            t1, drop = np.inf, -1
            for a in range(q):
                if r[a] > RATE_TOLERANCE and u[a] / r[a] < t1:
                    t1, drop = u[a] / r[a], a
            zz = float(direction @ direction)
            if zz <= DEPENDENT_TOLERANCE * float(n_p @ n_p) or q >= nv:  # (q = nv: A spans every direction)
                if drop < 0:  # n_p = N_A r with r <= 0: the Farkas certificate
                    z[:] = 0.0
                    if slot[p] < bucket:
                        z[slot[p]] = -1.0
                    for a, c in enumerate(act):
                        if slot[c] < bucket:
                            z[slot[c]] = r[a]
                    return INFEASIBLE
                t = t1  # dual step only: the constraint whose multiplier vanishes leaves A
            else:
                t2 = -s_p / (0.5 * zz)
                t = min(t1, t2)
                x = x + (0.5 * t) * direction
                if t2 <= t1:  # p becomes tight: it joins A
                    u = [m - t * ra for m, ra in zip(u, r)]
                    u.append(u_p + t)
                    act.append(p)
                    _orthogonalise(Q, R, q, n_p)
                    break
            u = [m - t * ra for m, ra in zip(u, r)]
            u_p += t
            del act[drop]
            del u[drop]
            for a in range(drop, len(act)):  # the columns after the dropped one change
                _orthogonalise(Q, R, a, normals[act[a]])
            s_p = float(n_p @ x - bounds[p])
