"""The pairwise infeasibility test (services/safety/reach.py and its kernel).

* the kernel gives the reference's answer on random rows;
* sound: whenever it says two rows cannot hold, an LP confirms that every velocity of the box
  violates one of the rows by more than the tolerance;
* it finds the two-row certificates it is meant for (two rows pulling apart; a row and the
  box), and says nothing of a feasible pair.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.safety import kernels, reach

optimize = pytest.importorskip("scipy.optimize")
TOL = 1e-5


def _kernel(C, lower, groups, active, lo, hi, tol=TOL, limit=reach.PAIR_LIMIT):
    return bool(kernels.pair_out_of_reach(C, lower, groups, active, lo, hi, tol, limit))


def _least_violation(C, lower, lo, hi) -> float:
    """LP: min t s.t. C_i q + t >= l_i for every row, q in the box."""
    n = C.shape[1]
    res = optimize.linprog(np.r_[np.zeros(n), 1.0], A_ub=np.hstack([-C, -np.ones((C.shape[0], 1))]), b_ub=-lower,
                           bounds=list(zip(lo, hi)) + [(None, None)], method="highs")
    assert res.status == 0
    return float(res.x[-1])


@pytest.mark.parametrize("seed", range(60))
def test_kernel_agrees_and_every_claim_is_true(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 8)), int(rng.integers(2, 24))
    C = rng.normal(size=(m, n))
    lo, hi = -rng.uniform(0.2, 1.5, n), rng.uniform(0.2, 1.5, n)
    lower = rng.normal(scale=1.5, size=m)
    lower[rng.random(m) < 0.1] = -np.inf
    groups = np.where(rng.random(m) < 0.7, -1, 0)
    active = rng.random(m) < 0.9
    said = reach.pair_out_of_reach(C, lower, groups, active, lo, hi, TOL)
    assert _kernel(C, lower, groups, active, lo, hi) == said
    if said:
        use = active & (groups < 0) & np.isfinite(lower)
        assert _least_violation(C[use], lower[use], lo, hi) > TOL


def test_two_rows_pulling_apart_and_a_feasible_pair():
    lo, hi = -np.ones(3), np.ones(3)
    groups, active = np.array([-1, -1]), np.ones(2, dtype=bool)
    # q0 >= 0.9 and -q0 - q1 >= 0.8: each alone reachable, together not (-q0 - q1 <= 0.1).
    C = np.array([[1.0, 0.0, 0.0], [-1.0, -1.0, 0.0]])
    apart = np.array([0.9, 0.8])
    assert not kernels.out_of_reach(C, apart, groups, active, lo, hi, TOL)  # no single row proves it
    for fn in (reach.pair_out_of_reach, _kernel):
        assert fn(C, apart, groups, active, lo, hi, TOL)
        assert not fn(C, np.array([0.9, -0.5]), groups, active, lo, hi, TOL)  # q = (0.9, -1, 0) holds both
        assert not fn(C, apart, np.array([-1, 0]), active, lo, hi, TOL)  # a relaxed row proves nothing
        assert not fn(C, apart, groups, np.array([True, False]), lo, hi, TOL)  # nor an inactive one
    # Within the tolerance it says nothing: the rows fail together by less than tol.
    assert 0 < _least_violation(C, np.array([0.9, 0.1 + TOL]), lo, hi) < TOL
    assert not reach.pair_out_of_reach(C, np.array([0.9, 0.1 + TOL]), groups, active, lo, hi, TOL)
