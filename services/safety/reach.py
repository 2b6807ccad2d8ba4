"""Pairwise infeasibility test of a stage's strict rows over the joint box (NumPy reference).

A stage fails when no velocity of the box satisfies its strict rows within ``check_tolerance``
(``filter._solve_working_set``). The row-wise test there catches a single row out of reach;
many infeasible cycles are two rows pulling apart (two body parts on opposite sides, or one
part and the box), which only a combination shows. For two strict rows ``i, j`` and ``a`` in
``[0, 1]``, every ``q`` of the box has::

    a (C_i q - l_i) + (1 - a) (C_j q - l_j) <= reach(a C_i + (1 - a) C_j) - (a l_i + (1 - a) l_j)

with ``reach(s) = max_{lo <= q <= hi} s^T q = sum_k max(s_k hi_k, s_k lo_k)``. If the right-hand
side is below ``-tol`` for some ``a``, one of the two rows is violated by more than ``tol`` at
every velocity of the box (a convex combination of the two violations exceeds ``tol``): a
Farkas certificate with two multipliers. ``a l_i + (1 - a) l_j - reach(...)`` is concave in
``a`` and linear between the points where a component of ``a C_i + (1 - a) C_j`` changes sign,
so its maximum is at one of those ``<= n`` points (or an end, the row-wise test): checking
them is exact.

Only the ``limit`` strict rows with the least reach margin (``reach(C_i) - l_i``) are paired,
so the test stays ``O(limit^2 n^2)``; it can only miss a certificate, never invent one.
``services.safety.kernels.pair_out_of_reach`` is the compiled version the filter runs.
"""

from __future__ import annotations

import numpy as np

#: Strict rows paired at most (the tightest ones): 16 rows, 120 pairs.
PAIR_LIMIT = 16


def _reach(s: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    return float(np.maximum(s * hi, s * lo).sum())


def pair_out_of_reach(C: np.ndarray, lower: np.ndarray, group_of_row: np.ndarray, active: np.ndarray,
                      lo: np.ndarray, hi: np.ndarray, tol: float, limit: int = PAIR_LIMIT) -> bool:
    """True if two active strict rows (group < 0, finite bound) cannot both hold within ``tol``
    anywhere in the box (module doc)."""
    rows = np.flatnonzero(active & (group_of_row < 0) & np.isfinite(lower))
    if rows.size < 2:
        return False
    margin = np.array([_reach(C[i], lo, hi) - lower[i] for i in rows])
    rows = rows[np.argsort(margin, kind="stable")[:limit]]
    for p in range(rows.size):
        for q in range(p + 1, rows.size):
            ci, cj, li, lj = C[rows[p]], C[rows[q]], lower[rows[p]], lower[rows[q]]
            d = ci - cj
            with np.errstate(divide="ignore", invalid="ignore"):
                cuts = -cj / d
            for a in cuts[(np.abs(d) > 1e-15) & (cuts > 0.0) & (cuts < 1.0)]:
                if a * li + (1.0 - a) * lj - _reach(a * ci + (1.0 - a) * cj, lo, hi) > tol:
                    return True
    return False
