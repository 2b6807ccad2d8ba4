"""A small dense LP, ``min c x`` s.t. ``row_lower <= A x``, ``col_lower <= x <= col_upper``, by HiGHS.

The lexicographic stage whose re-centred passes do not certify its relaxation gets one more pass
centred at the stage's exact LP optimum (``filter.HierarchicalCBFFilter._stage_lp_point``). With
the kernels that point comes from ``kernels.stage_lp`` (an active-set method, ~15-80 us); HiGHS is
its reference (``tests/unit/test_stage_lp.py``), the NumPy path's solver, and the fallback where
the kernel finds no answer. These LPs are tiny (the joints and a few relaxations, tens of rows), so
what a solve costs is the solver's set-up, not its simplex iterations: scipy's
``linprog(method="highs")`` spent ~3-5 ms on one here (its input checks and sparse conversion
around a ~1 ms HiGHS run), the longest step of the whole filter. :class:`StageLP` keeps one
``highspy.Highs`` (HiGHS's own Python interface, which scipy bundles a copy of) with its options
set once, and passes the dense rows as they are: ~0.4-0.5 ms for the same LPs on the same machine,
with the same optimum (to ~1e-14: another pivoting path without presolve, which such an LP does not
need).

Bounded: the dual simplex stops after ``iteration_limit`` iterations (an LP of this size needs
tens), and anything but an optimal status, or a non-finite point, is "no answer" (None): the
caller then keeps the passes' answer. An iteration count, not a time limit, so that the answer
does not depend on the machine's speed.
"""

from __future__ import annotations

import highspy
import numpy as np

#: Simplex iterations per solve: far above what these LPs need (tens), a bound on a bad one.
ITERATION_LIMIT = 1000


class StageLP:
    """One HiGHS instance, reused for every LP of a filter (not thread-safe: one per filter)."""

    def __init__(self, iteration_limit: int = ITERATION_LIMIT) -> None:
        h = highspy.Highs()
        for name, value in (("output_flag", False), ("presolve", "off"), ("solver", "simplex"),
                            ("simplex_iteration_limit", int(iteration_limit)), ("threads", 1)):
            if h.setOptionValue(name, value) != highspy.HighsStatus.kOk:
                raise RuntimeError(f"HiGHS refused option {name}={value!r}")
        self._highs = h
        self._shape: tuple[int, int] | None = None

    def solve(self, cost: np.ndarray, A: np.ndarray, row_lower: np.ndarray, col_lower: np.ndarray,
              col_upper: np.ndarray) -> np.ndarray | None:
        """The optimal ``x``, or None (infeasible, unbounded, iteration limit, non-finite).
        ``col_upper`` may hold ``inf``; ``A`` is dense ``(rows, cols)``."""
        m, nv = A.shape
        lp = highspy.HighsLp()
        lp.num_col_ = nv
        lp.num_row_ = m
        lp.col_cost_ = np.ascontiguousarray(cost, dtype=float)
        lp.col_lower_ = np.ascontiguousarray(col_lower, dtype=float)
        lp.col_upper_ = np.ascontiguousarray(col_upper, dtype=float)  # inf: kHighsInf
        lp.row_lower_ = np.ascontiguousarray(row_lower, dtype=float)
        lp.row_upper_ = np.full(m, highspy.kHighsInf)
        matrix = lp.a_matrix_
        matrix.format_ = highspy.MatrixFormat.kRowwise
        if self._shape != (m, nv):  # the dense pattern's indices, per shape
            self._shape = (m, nv)
            self._start = np.arange(0, m * nv + 1, nv, dtype=np.int32)
            self._index = np.tile(np.arange(nv, dtype=np.int32), m)
        matrix.start_ = self._start
        matrix.index_ = self._index
        matrix.value_ = np.ascontiguousarray(A, dtype=float).ravel()
        h = self._highs
        if h.passModel(lp) == highspy.HighsStatus.kError:
            return None
        if h.run() == highspy.HighsStatus.kError or h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        x = np.array(h.getSolution().col_value, dtype=float)
        return x if x.shape == (nv,) and np.isfinite(x).all() else None
