"""Exact answer of a filter QP from the active set an (early) ProxSuite iterate identifies.

Every QP ``filter._solve_qp`` hands to ProxSuite has, after its scaling, the form::

    min_x  x^T x + g^T x    s.t.  C_i x >= l_i  (i < k),   lo <= x <= hi

(``H = 2 I``; padding rows have ``l_i = -inf``). ProxSuite's proximal ALM converges to the
optimum only up to ``eps_abs`` and, at paper size, spends most of its ~10-70 outer iterations
refining an answer whose active set it already knows. Given a guess of that set (rows with a
negative multiplier ``z_i``, box entries with a non-zero one: ProxSuite's sign convention), the
optimum is the solution of a small linear system: with ``B`` the box entries held at a bound
(``x_B`` fixed), ``F`` the free ones and ``A`` the active rows,

    x_F = (C_AF^T lam - g_F) / 2,     (C_AF C_AF^T) lam = 2 (l_A - C_AB x_B) + C_AF g_F

(stationarity ``2 x + g - C^T lam - mu_lo + mu_hi = 0`` with the active rows as equalities).
The candidate is **accepted only if it passes the full KKT test**: primal feasibility of every
row and of the box (within ``ptol``), ``lam >= -dtol`` on the active rows, and the right sign of
the box multipliers ``s_j = 2 x_j + g_j - (C_A^T lam)_j`` (``>= -dtol`` at a lower bound, ``<=
dtol`` at an upper one). The primal and the box-sign tolerances are widened by the rounding
each value carries (``ROUNDING``: 16 eps per unit of the terms it sums; negligible unless the
multipliers are huge, as the ~1e8 of the 1e6-weighted staged QPs, whose active rows then hold
only to ~1e-8). The QP is strictly convex, so a point passing the test *is* its unique optimum
(to the tolerances), whatever produced the guess; a wrong guess only fails the test (then
ProxSuite carries on). Rows that depend on stronger ones (a degenerate active set, e.g.
two spheres of one link) are left out of the system: their multiplier is 0.

An early iterate's set is often one entry off. A few rounds of correction (a primal-dual
active-set step: drop a row with a negative multiplier, free a wrongly held bound, hold a
free entry outside the box, add a violated row) each followed by the same test fix most of
these; the test, not the correction, is what makes the answer optimal.

What it buys: the answer is exact (no ``eps_abs`` excursion out of the box), it is a
deterministic function of the data and the active set (ProxSuite's last digits depend on the
memory alignment of its buffers: seen as run-to-run differences of ``hcbf eval table3``), and a
solve can stop as soon as the active set is right (``FilterConfig.polish_iter``).

The same test makes a *guessed* active set as good as ProxSuite's: ``guess_multipliers`` marks
the rows the box-only minimiser ``clip(-g / 2)`` violates (ordered by how much) and the box
entries it is clipped at; when that set, after the corrections, passes the test, its point is
the optimum and ProxSuite is not called (``FilterConfig.polish_guess``). Otherwise ProxSuite
solves the QP as before; at each of its polish points the set its *primal* iterate holds
tight (``tight_multipliers``) is tried after the multipliers' set (it is right more often early
on: on the bench's staged solves that no guess answered, after 3 outer iterations, 35 % against
20 %). A guess can only save iterations, never change an answer; it can also find the optimum
of a QP ProxSuite does not solve within its cap (that stage then succeeds instead of falling
back).

The functions here are the NumPy references; ``services.safety.kernels`` has the compiled
versions the filter runs (same arithmetic; tests/unit/test_polish.py compares them), and runs
the guesses with their polish in one call (``kernels.guessed``, ``kernels.polished_iterate``).
"""

from __future__ import annotations

import numpy as np

#: Primal (row / box) and dual (multiplier sign) tolerances of the KKT test, in the scaled QP's
#: units (unit-norm rows, Hessian 2 I): far below the filter's check_tolerance (1e-5).
PRIMAL_TOLERANCE = 1e-9
DUAL_TOLERANCE = 1e-9
#: Smallest Cholesky pivot (relative to the largest diagonal) of a row kept in the system.
PIVOT_TOLERANCE = 1e-10
#: A multiplier this far from 0 marks its row / box entry active.
ACTIVE_MULTIPLIER = 1e-12
#: Corrections of the active set tried before giving up (each: one small linear solve): from
#: ProxSuite's multipliers (near the answer), and from a guess made before any iteration. The
#: guesses had 24 until the dual active-set method followed them: the rounds past 8 rescued few
#: QPs, which that method decides anyway, and made a miss cost 2-3 times more (bench fallback
#: states, fastest of 5: p90 paper 185 -> 176 us, large 361 -> 334).
ROUNDS = 8
GUESS_ROUNDS = 8
#: The KKT test's allowance for rounding, per unit of the terms a value sums (``polish``): 16
#: machine epsilons, far below the tolerances above unless the multipliers are huge.
ROUNDING = 16 * float(np.finfo(float).eps)
#: A row within this of its bound (scaled units) at a ProxSuite iterate is guessed active.
TIGHT_TOLERANCE = 1e-6


def _kkt_point(C, lower, l_box, u_box, g, rows, state):
    """``(x, lam, kept)`` of the equality-constrained QP of one active set.

    ``M = C_AF C_AF^T`` is factorised row by row in the order given (strongest first); a row
    whose pivot is below ``PIVOT_TOLERANCE`` (relative) depends on the rows before it and is left
    out (``kept`` lists the rows used)."""
    fixed = state != 0
    free = ~fixed
    x = np.where(state == 1, l_box, np.where(state == 2, u_box, 0.0))
    CF = C[:, free]
    scale = max(1.0, max(((CF[i] @ CF[i]) for i in rows), default=1.0))
    kept: list[int] = []
    L = np.zeros((len(rows), len(rows)))
    nfree = int(np.count_nonzero(free))
    for i in rows:
        a = len(kept)
        if a >= nfree:  # as many rows as free entries: any further row depends on them
            continue
        col = np.array([CF[i] @ CF[j] for j in kept])
        ell = np.zeros(a)
        for p in range(a):  # forward substitution, in order
            ell[p] = (col[p] - L[p, :p] @ ell[:p]) / L[p, p]
        d = CF[i] @ CF[i] - ell @ ell
        if d < PIVOT_TOLERANCE * scale:
            continue
        L[a, :a] = ell
        L[a, a] = np.sqrt(d)
        kept.append(i)
    a = len(kept)
    L = L[:a, :a]
    CA = C[kept]
    rhs = 2.0 * (lower[kept] - CA[:, fixed] @ x[fixed]) + CA[:, free] @ g[free]
    y, lam = np.zeros(a), np.zeros(a)
    for p in range(a):
        y[p] = (rhs[p] - L[p, :p] @ y[:p]) / L[p, p]
    for p in range(a - 1, -1, -1):
        lam[p] = (y[p] - L[p + 1:, p] @ lam[p + 1:]) / L[p, p]
    x[free] = (CA[:, free].T @ lam - g[free]) / 2.0
    return x, lam, kept


def polish(
    C: np.ndarray,
    lower: np.ndarray,
    k: int,
    l_box: np.ndarray,
    u_box: np.ndarray,
    g: np.ndarray,
    z: np.ndarray,
    ptol: float = PRIMAL_TOLERANCE,
    dtol: float = DUAL_TOLERANCE,
    rounds: int = ROUNDS,
    act_rows: np.ndarray | None = None,
    act_state: np.ndarray | None = None,
    act_lam: np.ndarray | None = None,
) -> np.ndarray | None:
    """The exact optimum from the active set of ``z`` (rows ``0..k-1`` of ``C`` / ``lower``, then
    the box; ProxSuite's ``results.z``), corrected for at most ``rounds`` rounds, or None.

    Each round solves the KKT system of the current set and, if the point fails the test,
    changes the set by one entry, in this order: drop the active row with the most negative
    multiplier; free the bound entry with the most wrongly signed multiplier; hold the free entry
    furthest outside the box at that bound; add the most violated row (factorised first).

    On success, the final active set goes to ``act_rows`` (its count, then the rows strongest
    first), their multipliers to ``act_lam`` and the box state to ``act_state`` (0 free, 1 / 2 at
    the lower / upper bound), when given."""
    nv = g.shape[0]
    bucket = C.shape[0]
    if z.shape[0] != bucket + nv:
        return None
    zr, zb = z[:k], z[bucket:]
    finite = np.isfinite(lower[:k])
    rows = [int(i) for i in np.flatnonzero((zr < -ACTIVE_MULTIPLIER) & finite)]
    weight = {i: -float(zr[i]) for i in rows}  # factorisation order (strongest first)
    pinned = l_box >= u_box
    state = np.where(pinned | (zb < -ACTIVE_MULTIPLIER), 1, np.where(zb > ACTIVE_MULTIPLIER, 2, 0))
    if not np.isfinite(np.where(state == 1, l_box, np.where(state == 2, u_box, 0.0))).all():
        return None
    for _ in range(rounds):
        rows.sort(key=lambda i: -weight.get(i, 0.0))
        x, lam, rows = _kkt_point(C, lower, l_box, u_box, g, rows, state)
        if len(rows) and lam.min() < -dtol:
            del rows[int(np.argmin(lam))]
            continue
        # Rounding: each entry's stationarity sum (and a free entry's value) carries an error of
        # about eps * (|2 x_j| + |g_j| + sum_a |C_aj lam_a|); it only matters with huge
        # multipliers (~1e8 in the 1e6-weighted staged QPs), and the tests allow that much.
        fuzz = ROUNDING * (2.0 * np.abs(x) + np.abs(g) + np.abs(C[rows]).T @ np.abs(lam))
        s = 2.0 * x + g - C[rows].T @ lam
        wrong = np.where((state == 1) & ~pinned, -s, np.where(state == 2, s, -np.inf)) - fuzz
        if wrong.max() > dtol:
            state[int(np.argmax(wrong))] = 0
            continue
        out = np.where(state == 0, np.maximum(l_box - x, x - u_box), -np.inf) - fuzz
        if out.max() > ptol:
            j = int(np.argmax(out))
            state[j] = 1 if x[j] < l_box[j] else 2
            continue
        x = np.minimum(np.maximum(x, l_box), u_box)
        slack = np.where(finite, C[:k] @ x - lower[:k] + np.abs(C[:k]) @ np.where(state == 0, fuzz, 0.0), np.inf)
        if k and slack.min() < -ptol:
            # Factorised first: a row added last would be the one left out as dependent when the
            # set already has as many rows as free entries, and be added again, round after round.
            add = int(np.argmin(slack))
            weight[add] = max((weight.get(i, 0.0) for i in rows), default=0.0) + 1.0
            rows.append(add)
            continue
        if act_rows is not None and act_state is not None:
            act_rows[0] = len(rows)
            act_rows[1:1 + len(rows)] = rows
            act_state[:] = state
        if act_lam is not None:
            act_lam[:len(rows)] = lam
        return x
    return None


def _box_guess(g: np.ndarray, l_box: np.ndarray, u_box: np.ndarray, bucket: int) -> tuple[np.ndarray, np.ndarray]:
    """``(x0, z)``: the box-only optimum ``x0 = clip(-g / 2, l_box, u_box)`` and multipliers (layout
    of ``guess_multipliers``) marking only its clipped box entries (-1 lower, +1 upper)."""
    v = -0.5 * g
    z = np.zeros(bucket + g.shape[0])
    z[bucket:] = np.where(v < l_box, -1.0, np.where(v > u_box, 1.0, 0.0))
    return np.minimum(np.maximum(v, l_box), u_box), z


def guess_multipliers(C: np.ndarray, lower: np.ndarray, k: int, l_box: np.ndarray, u_box: np.ndarray,
                      g: np.ndarray) -> np.ndarray:
    """Multipliers in ProxSuite's layout (``[rows of C; box]``, its sign convention) of a guessed
    active set: the rows ``0..k-1`` that ``x0 = clip(-g / 2, l_box, u_box)`` (the box-only
    optimum) violates, each weighted by its violation (the factorisation order of ``polish``),
    and the box entries ``x0`` is clipped at (``-1`` lower, ``+1`` upper)."""
    x0, z = _box_guess(g, l_box, u_box, C.shape[0])
    with np.errstate(invalid="ignore"):
        viol = np.where(np.isfinite(lower[:k]), lower[:k] - C[:k] @ x0, 0.0)
    z[:k] = np.where(viol > 0.0, -viol, 0.0)
    return z


def previous_multipliers(idx: np.ndarray, prev_rows: np.ndarray, prev_state: np.ndarray, n: int, C: np.ndarray,
                         lower: np.ndarray, k: int, l_box: np.ndarray, u_box: np.ndarray,
                         g: np.ndarray) -> np.ndarray:
    """Multipliers (layout of ``guess_multipliers``) of the active set a previous QP of the same
    cycle ended with: ``prev_rows`` (count, then the rows strongest first, as indices of the
    cycle's rows: ``idx`` maps this QP's rows to them) and ``prev_state`` (box state of the first
    ``n`` entries, the joints). Other entries (relaxation variables) get
    ``guess_multipliers``'s."""
    bucket = C.shape[0]
    z = _box_guess(g, l_box, u_box, bucket)[1]  # the relaxation entries' guess
    count = int(prev_rows[0])
    order = {int(r): count - a for a, r in enumerate(prev_rows[1:1 + count])}
    z[:k] = [-float(order.get(int(r), 0)) for r in idx[:k]]
    z[bucket:bucket + n] = np.where(prev_state[:n] == 1, -1.0, np.where(prev_state[:n] == 2, 1.0, 0.0))
    return z


def tight_multipliers(C: np.ndarray, lower: np.ndarray, k: int, l_box: np.ndarray, u_box: np.ndarray,
                      x: np.ndarray, tol: float = TIGHT_TOLERANCE) -> np.ndarray:
    """Multipliers (layout of ``guess_multipliers``) of the set a point ``x`` (a ProxSuite
    iterate) holds tight: rows within ``tol`` of their bound or violated (weighted ``1 +
    violation``), box entries within ``tol`` of a bound."""
    nv, bucket = x.shape[0], C.shape[0]
    z = np.zeros(bucket + nv)
    z[bucket:] = np.where(x <= l_box + tol, -1.0, np.where(x >= u_box - tol, 1.0, 0.0))
    with np.errstate(invalid="ignore"):
        short = np.where(np.isfinite(lower[:k]), lower[:k] - C[:k] @ x, -np.inf)
    z[:k] = np.where(short > -tol, -1.0 - np.maximum(short, 0.0), 0.0)
    return z
