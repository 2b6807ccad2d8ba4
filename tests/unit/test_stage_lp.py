"""services.safety.stage_lp: HiGHS's optimum of small dense LPs, or None."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from services.safety import kernels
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


# -- kernels.stage_lp: the compiled driver's LP point, HiGHS its reference ---------------------

needs_kernels = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled")


def _stage(rng: np.random.Generator, degenerate: bool = False):
    """A lexicographic stage's LP as the filter poses it: rows with their groups (-1 strict), the
    rows taking part, caps (some infinite), the last group the stage's, the box, and a start that
    holds the strict rows (the stage's last pass). ``degenerate``: many rows tight at one point."""
    m, n, ng = int(rng.integers(1, 60)), int(rng.integers(1, 9)), int(rng.integers(1, 4))
    C = rng.normal(size=(m, n))
    q0 = rng.uniform(-0.5, 0.5, n)
    groups = rng.integers(-1, ng, m)
    slack = np.where(rng.random(m) < 0.7, 0.0, rng.uniform(0.0, 0.3, m)) if degenerate else rng.uniform(0, 0.3, m)
    lower = C @ q0 - slack + np.where(groups >= 0, rng.uniform(0.0, 1.0, m), 0.0)
    lower[rng.random(m) < 0.05] = -np.inf  # unactuated rows
    active = rng.random(m) < 0.9
    caps = np.where(rng.random(ng) < 0.5, np.inf, rng.uniform(1.0, 5.0, ng))
    return C, lower, groups, active, caps, ng - 1, np.full(n, -1.0), np.full(n, 1.0), q0


def _highs(C, lower, groups, active, caps, stage_group, lo, hi):
    n, ng = lo.size, caps.size
    use = active & np.isfinite(lower)
    A = np.zeros((use.sum(), n + ng))
    A[:, :n] = C[use]
    g = groups[use]
    A[np.flatnonzero(g >= 0), n + g[g >= 0]] = 1.0
    cost = np.zeros(n + ng)
    cost[n + stage_group] = 1.0
    return StageLP().solve(cost, A, lower[use], np.r_[lo, np.zeros(ng)], np.r_[hi, caps]), A, use


@needs_kernels
@pytest.mark.parametrize("degenerate", [False, True])
def test_the_lp_kernel_finds_highs_optimum(degenerate: bool) -> None:
    rng = np.random.default_rng(3 + degenerate)
    for _ in range(300):
        C, lower, groups, active, caps, sg, lo, hi, q0 = _stage(rng, degenerate)
        n = lo.size
        out = np.full(n + caps.size, np.nan)
        assert kernels.stage_lp(C, lower, groups, active, caps, sg, lo, hi, q0, kernels.LP_STEPS, 1e-5, out)
        ref, A, use = _highs(C, lower, groups, active, caps, sg, lo, hi)
        assert ref is not None
        assert out[n + sg] == pytest.approx(ref[n + sg], abs=1e-9)  # the same optimum
        # A feasible point: the rows, the box, the caps.
        assert (A @ out >= lower[use] - 1e-9).all()
        assert (out[:n] >= lo).all() and (out[:n] <= hi).all()
        assert (out[n:] >= -1e-12).all() and (out[n:] <= caps + 1e-12).all()


@needs_kernels
def test_the_lp_kernel_takes_a_start_within_the_shift_and_refuses_one_beyond() -> None:
    rng = np.random.default_rng(7)
    C, lower, groups, active, caps, sg, lo, hi, q0 = _stage(rng)
    strict = np.flatnonzero((groups < 0) & active & np.isfinite(lower))
    while not strict.size:
        C, lower, groups, active, caps, sg, lo, hi, q0 = _stage(rng)
        strict = np.flatnonzero((groups < 0) & active & np.isfinite(lower))
    n = lo.size
    out = np.empty(n + caps.size)
    ref, _, _ = _highs(C, lower, groups, active, caps, sg, lo, hi)
    # The start breaks a strict row by 1e-7: the row is taken as held there (the optimum of rows
    # at most that much looser).
    i = strict[0]
    tight = lower.copy()
    tight[i] = C[i] @ q0 + 1e-7
    assert kernels.stage_lp(C, tight, groups, active, caps, sg, lo, hi, q0, kernels.LP_STEPS, 1e-5, out)
    ref_tight, _, _ = _highs(C, tight, groups, active, caps, sg, lo, hi)
    if ref_tight is not None:
        assert out[n + sg] <= ref_tight[n + sg] + 1e-9
    assert out[n + sg] >= ref[n + sg] - 1e-9
    # By more than the shift limit: no answer (the start is not the stage's pass).
    tight[i] = C[i] @ q0 + 1e-3
    assert not kernels.stage_lp(C, tight, groups, active, caps, sg, lo, hi, q0, kernels.LP_STEPS, 1e-5, out)


@needs_kernels
def test_the_lp_kernel_gives_no_answer_out_of_steps_or_posed_wrong() -> None:
    rng = np.random.default_rng(8)
    C, lower, groups, active, caps, sg, lo, hi, q0 = _stage(rng)
    n = lo.size
    out = np.empty(n + caps.size)
    assert kernels.stage_lp(C, lower, groups, active, caps, sg, lo, hi, q0, kernels.LP_STEPS, 1e-5, out)
    assert not kernels.stage_lp(C, lower, groups, active, caps, sg, lo, hi, q0, 0, 1e-5, out)
    assert not kernels.stage_lp(C, lower, groups, active, caps, caps.size, lo, hi, q0, kernels.LP_STEPS, 1e-5, out)
    assert not kernels.stage_lp(C, lower, groups, active, caps, -1, lo, hi, q0, kernels.LP_STEPS, 1e-5, out)
    bad = q0.copy()
    bad[0] = np.nan
    assert not kernels.stage_lp(C, lower, groups, active, caps, sg, lo, hi, bad, kernels.LP_STEPS, 1e-5, out)
    # Shapes that do not match (numba checks no bounds: the kernel does).
    assert not kernels.stage_lp(C, lower, groups, active, caps, sg, lo, hi, q0, kernels.LP_STEPS, 1e-5, out[:-1])
    assert not kernels.stage_lp(C, lower[:-1], groups, active, caps, sg, lo, hi, q0, kernels.LP_STEPS, 1e-5, out)
    assert not kernels.stage_lp(C, lower, groups, active, caps, sg, lo, hi[:-1], q0, kernels.LP_STEPS, 1e-5, out)
    assert not kernels.stage_lp(C[:, :-1].copy(), lower, groups, active, caps, sg, lo, hi, q0, kernels.LP_STEPS,
                                1e-5, out)
    # A group index past the stage's groups.
    wrong = groups.copy()
    wrong[np.flatnonzero(active & np.isfinite(lower))[0]] = caps.size
    assert not kernels.stage_lp(C, lower, wrong, active, caps, sg, lo, hi, q0, kernels.LP_STEPS, 1e-5, out)
