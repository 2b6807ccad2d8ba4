"""services.safety.stage_lp: HiGHS's optimum of small dense LPs, or None."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from services.safety.stage_lp import StageLP


def _random_lp(rng: np.random.Generator, m: int, n: int):
    """A feasible LP shaped like a lexicographic stage: n joints in a box, one relaxation t >= 0
    (the cost), rows ``C q + t >= l`` (some without t: strict), a point known to hold them."""
    C = rng.normal(size=(m, n))
    q0 = rng.uniform(-0.5, 0.5, n)
    relaxed = rng.random(m) < 0.6
    lower = C @ q0 - rng.uniform(0.0, 0.3, m) + np.where(relaxed, rng.uniform(0.0, 1.0, m), 0.0)
    A = np.hstack([C, relaxed[:, None].astype(float)])
    cost = np.r_[np.zeros(n), 1.0]
    col_lower = np.r_[np.full(n, -1.0), 0.0]
    col_upper = np.r_[np.full(n, 1.0), np.inf]
    return cost, A, lower, col_lower, col_upper


def test_optimum_equals_scipys_highs_on_random_stage_lps() -> None:
    rng = np.random.default_rng(0)
    lp = StageLP()
    for _ in range(200):
        m, n = int(rng.integers(1, 40)), int(rng.integers(1, 9))
        cost, A, lower, col_lower, col_upper = _random_lp(rng, m, n)
        x = lp.solve(cost, A, lower, col_lower, col_upper)
        bounds = list(zip(col_lower, [None if np.isinf(u) else u for u in col_upper]))
        ref = linprog(cost, A_ub=-A, b_ub=-lower, bounds=bounds, method="highs")
        assert ref.status == 0 and x is not None
        assert cost @ x == pytest.approx(ref.fun, abs=1e-9)
        # Feasible: rows (within HiGHS's feasibility tolerance) and bounds.
        assert (A @ x >= lower - 1e-7).all()
        assert (x >= col_lower - 1e-9).all() and (x <= col_upper + 1e-9).all()


def test_no_answer_when_infeasible_unbounded_or_over_the_iteration_limit() -> None:
    lp = StageLP()
    # q <= -1 and q >= 1 in the box [-2, 2]: infeasible.
    assert lp.solve(np.zeros(1), np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]), np.full(1, -2.0),
                    np.full(1, 2.0)) is None
    # min -t with t >= 0 unbounded above.
    assert lp.solve(np.array([-1.0]), np.array([[1.0]]), np.array([0.0]), np.zeros(1), np.full(1, np.inf)) is None
    rng = np.random.default_rng(1)
    cost, A, lower, col_lower, col_upper = _random_lp(rng, 30, 8)
    assert StageLP().solve(cost, A, lower, col_lower, col_upper) is not None
    assert StageLP(iteration_limit=1).solve(cost, A, lower, col_lower, col_upper) is None
    # The same instance answers again after a failure, and with another shape.
    assert lp.solve(cost, A, lower, col_lower, col_upper) is not None
    assert lp.solve(cost, A[:5], lower[:5], col_lower, col_upper) is not None
