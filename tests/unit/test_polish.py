"""The polish of a filter QP (services/safety/polish.py): the exact optimum of the active set
ProxSuite's multipliers identify, accepted only through the KKT test.

* on random QPs of the filter's scaled form, the polished point is the high-accuracy ProxSuite
  optimum, and the compiled kernel gives the reference's point;
* from a wrong or empty guess it returns either that optimum or None, never another point;
* an infeasible problem gives None; dependent (duplicated) rows do not stop it;
* through the filter: answers with and without the polish agree to the solver's tolerance, and
  polished answers lie inside the joint box exactly.
"""

from __future__ import annotations

import numpy as np
import proxsuite
import pytest

from services.safety import kernels, polish
from services.safety.filter import FilterConfig, HierarchicalCBFFilter
from services.safety.step import SafetyStep
from shared.robot.model import RobotModel
from filter_pairs import same_or_rescued


def _qp(rng: np.random.Generator, nv: int = 8, k: int = 6, bucket: int = 8, feasible: bool = True):
    """A QP as ``filter._solve_qp`` hands it over: H = 2 I, unit-norm rows, padding rows."""
    C = np.zeros((bucket, nv))
    C[:k] = rng.normal(size=(k, nv))
    C[:k] /= np.linalg.norm(C[:k], axis=1, keepdims=True)
    lo, hi = -rng.uniform(0.2, 2.0, nv), rng.uniform(0.2, 2.0, nv)
    x0 = rng.uniform(0.5 * lo, 0.5 * hi)
    lower = np.full(bucket, -np.inf)
    lower[:k] = C[:k] @ x0 + rng.uniform(-0.3, 0.3, k)
    if not feasible:
        lower[:k] = C[:k] @ x0 + 50.0
    g = rng.normal(scale=3.0, size=nv)
    return C, lower, k, lo, hi, g


def _proxsuite(C, lower, lo, hi, g, eps=1e-12, max_iter=10_000):
    bucket, nv = C.shape
    qp = proxsuite.proxqp.dense.QP(nv, 0, bucket, True)
    s = qp.settings
    s.eps_abs, s.eps_rel, s.max_iter, s.verbose = eps, 0.0, max_iter, False
    qp.init(2.0 * np.eye(nv), g, None, None, C, lower, np.full(bucket, np.inf), lo, hi, compute_preconditioner=False)
    qp.solve()
    return qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED, \
        np.array(qp.results.x), np.array(qp.results.z)


def _kernel(C, lower, k, lo, hi, g, z, act_rows=None, act_state=None, act_lam=None):
    nv = g.shape[0]
    out = np.empty(nv)
    act_rows = np.zeros(nv + 1, dtype=np.int64) if act_rows is None else act_rows
    act_state = np.zeros(nv, dtype=np.int64) if act_state is None else act_state
    act_lam = np.zeros(nv) if act_lam is None else act_lam
    ok = kernels.polish(C, lower, k, lo, hi, g, z, polish.PRIMAL_TOLERANCE, polish.DUAL_TOLERANCE,
                        polish.PIVOT_TOLERANCE, polish.ACTIVE_MULTIPLIER, polish.ROUNDS, out, act_rows, act_state,
                        act_lam)
    return out if ok else None


@pytest.mark.parametrize("seed", range(40))
def test_polished_point_is_the_optimum_and_the_kernel_agrees(seed):
    rng = np.random.default_rng(seed)
    C, lower, k, lo, hi, g = _qp(rng, nv=int(rng.integers(7, 11)), k=int(rng.integers(1, 9)), bucket=8)
    solved, x_ref, z = _proxsuite(C, lower, lo, hi, g)
    assert solved
    nv = g.shape[0]
    rows, state = np.zeros(nv + 1, dtype=np.int64), np.zeros(nv, dtype=np.int64)
    x = polish.polish(C, lower, k, lo, hi, g, z, act_rows=rows, act_state=state)
    assert x is not None
    np.testing.assert_allclose(x, x_ref, atol=1e-7)
    assert np.all(x >= lo) and np.all(x <= hi)  # exactly inside the box
    rows_k, state_k = np.zeros(nv + 1, dtype=np.int64), np.zeros(nv, dtype=np.int64)
    xk = _kernel(C, lower, k, lo, hi, g, z, rows_k, state_k)
    assert xk is not None
    np.testing.assert_allclose(xk, x, atol=1e-12)
    # The active set it reports: the same from both, and it is the point's own.
    np.testing.assert_array_equal(rows_k[:1 + rows[0]], rows[:1 + rows[0]])
    np.testing.assert_array_equal(state_k, state)
    active = rows[1:1 + rows[0]]
    np.testing.assert_allclose(C[active] @ x, lower[active], atol=1e-9)
    np.testing.assert_array_equal(x[state == 1], lo[state == 1])
    np.testing.assert_array_equal(x[state == 2], hi[state == 2])
    # From that set alone (previous_multipliers, as the next QP of a cycle would start) the
    # same point, without any ProxSuite iterate.
    idx = np.arange(k)
    for fn in (polish.previous_multipliers, _previous_kernel):
        z_prev = fn(idx, rows, state, nv, C, lower, k, lo, hi, g)
        np.testing.assert_allclose(_kernel(C, lower, k, lo, hi, g, z_prev), x, atol=1e-12)


def _guess_kernel(C, lower, k, lo, hi, g):
    z = np.full(C.shape[0] + g.shape[0], np.nan)
    kernels.guess_multipliers(C, lower, k, lo, hi, g, z)
    return z


def _tight_kernel(C, lower, k, lo, hi, x):
    z = np.full(C.shape[0] + x.shape[0], np.nan)
    kernels.tight_multipliers(C, lower, k, lo, hi, x, polish.TIGHT_TOLERANCE, z)
    return z


@pytest.mark.parametrize("seed", range(20))
def test_tight_multipliers_mark_what_a_point_holds_tight(seed):
    rng = np.random.default_rng(400 + seed)
    C, lower, k, lo, hi, g = _qp(rng, nv=8, k=int(rng.integers(1, 8)), bucket=8)
    solved, x_ref, _ = _proxsuite(C, lower, lo, hi, g)
    assert solved
    x = x_ref + rng.normal(scale=1e-8, size=x_ref.shape)  # an iterate near the optimum
    z = polish.tight_multipliers(C, lower, k, lo, hi, x)
    np.testing.assert_allclose(_tight_kernel(C, lower, k, lo, hi, x), z, rtol=1e-12, atol=1e-15)
    short = lower[:k] - C[:k] @ x
    assert np.array_equal(z[:k] < 0, short > -polish.TIGHT_TOLERANCE)
    assert not z[k:8].any()
    at_lo, at_hi = x <= lo + polish.TIGHT_TOLERANCE, x >= hi - polish.TIGHT_TOLERANCE
    np.testing.assert_array_equal(z[8:], np.where(at_lo, -1.0, np.where(at_hi, 1.0, 0.0)))
    # Near the optimum that set is the optimum's: the polish gives the optimum from it.
    xp = polish.polish(C, lower, k, lo, hi, g, z)
    assert xp is not None
    np.testing.assert_allclose(xp, x_ref, atol=1e-7)


def _previous_kernel(idx, rows, state, n, C, lower, k, lo, hi, g):
    z = np.full(C.shape[0] + g.shape[0], np.nan)
    kernels.previous_multipliers(idx, rows, state, n, C, lower, k, lo, hi, g, z)
    return z


@pytest.mark.parametrize("seed", range(20))
def test_guessed_multipliers_mark_what_the_box_only_optimum_breaks(seed):
    rng = np.random.default_rng(300 + seed)
    C, lower, k, lo, hi, g = _qp(rng, nv=8, k=int(rng.integers(1, 8)), bucket=8)
    z = polish.guess_multipliers(C, lower, k, lo, hi, g)
    np.testing.assert_allclose(_guess_kernel(C, lower, k, lo, hi, g), z, rtol=1e-12, atol=1e-15)
    x0 = np.clip(-g / 2, lo, hi)
    violation = lower[:k] - C[:k] @ x0
    np.testing.assert_allclose(z[:k], np.where(violation > 0, -violation, 0.0))
    assert not z[k:8].any()  # padding rows
    np.testing.assert_array_equal(z[8:], np.where(-g / 2 < lo, -1.0, np.where(-g / 2 > hi, 1.0, 0.0)))
    # Mapped through idx: only the previous set's rows that this QP holds, strongest first.
    idx = np.array([5, 9, 2, 7, 11, 3, 4, 6])[:k]
    rows, state = np.array([3, 7, 2, 42, 0, 0, 0, 0, 0]), np.array([1, 0, 2, 0, 0, 0, 0, 0])
    zp = polish.previous_multipliers(idx, rows, state, 7, C, lower, k, lo, hi, g)
    np.testing.assert_allclose(_previous_kernel(idx, rows, state, 7, C, lower, k, lo, hi, g), zp, rtol=1e-12,
                               atol=1e-15)
    order = {7: -3.0, 2: -2.0, 42: -1.0}
    np.testing.assert_array_equal(zp[:k], [order.get(int(r), 0.0) for r in idx])
    np.testing.assert_array_equal(zp[8:15], [-1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    assert zp[15] == z[15]  # the relaxation entry: the box-only guess


@pytest.mark.parametrize("seed", range(40))
def test_a_wrong_guess_gives_the_optimum_or_nothing(seed):
    rng = np.random.default_rng(100 + seed)
    C, lower, k, lo, hi, g = _qp(rng)
    solved, x_ref, z_ref = _proxsuite(C, lower, lo, hi, g)
    assert solved
    for z in (np.zeros_like(z_ref), -np.abs(rng.normal(size=z_ref.shape)), rng.normal(size=z_ref.shape),
              np.where(rng.random(z_ref.shape) < 0.3, 0.0, z_ref)):
        for x in (polish.polish(C, lower, k, lo, hi, g, z), _kernel(C, lower, k, lo, hi, g, z)):
            if x is not None:
                np.testing.assert_allclose(x, x_ref, atol=1e-7)


def test_an_infeasible_problem_is_never_polished():
    for seed in range(20):
        rng = np.random.default_rng(200 + seed)
        C, lower, k, lo, hi, g = _qp(rng, feasible=False)
        solved, _, z = _proxsuite(C, lower, lo, hi, g, eps=1e-9, max_iter=200)
        assert not solved
        for guess in (z, np.zeros_like(z), -np.ones_like(z), polish.guess_multipliers(C, lower, k, lo, hi, g)):
            assert polish.polish(C, lower, k, lo, hi, g, guess) is None
            assert _kernel(C, lower, k, lo, hi, g, guess) is None


@pytest.mark.parametrize("shape, seed", [((8, 6, 8), 74), ((8, 6, 8), 126), ((8, 8, 8), 32), ((7, 10, 16), 16),
                                         ((7, 10, 16), 23), ((9, 12, 16), 54)])
def test_an_added_row_is_factorised_first(shape, seed):
    # QPs on which the box guess's corrections cycled while an added row went last in the
    # factorisation order: with a full set it was the row left out as dependent, then added
    # again, round after round. Factorised first, the corrections reach the optimum (within 24
    # rounds, more than the guesses' GUESS_ROUNDS: the dual active-set method follows them).
    ROUNDS_NEEDED = 24
    nv, k, bucket = shape
    C, lower, k, lo, hi, g = _qp(np.random.default_rng(seed), nv, k, bucket)
    solved, x_ref, _ = _proxsuite(C, lower, lo, hi, g)
    assert solved
    z = polish.guess_multipliers(C, lower, k, lo, hi, g)
    out = np.empty(nv)
    act_rows, act_state, act_lam = np.zeros(nv + 1, dtype=np.int64), np.zeros(nv, dtype=np.int64), np.zeros(nv)
    assert kernels.polish(C, lower, k, lo, hi, g, z.copy(), polish.PRIMAL_TOLERANCE, polish.DUAL_TOLERANCE,
                          polish.PIVOT_TOLERANCE, polish.ACTIVE_MULTIPLIER, ROUNDS_NEEDED, out, act_rows,
                          act_state, act_lam)
    x = polish.polish(C, lower, k, lo, hi, g, z, rounds=ROUNDS_NEEDED)
    assert x is not None
    np.testing.assert_allclose(x, x_ref, atol=1e-7)
    np.testing.assert_allclose(out, x_ref, atol=1e-7)


def test_dependent_rows_are_left_out_of_the_system():
    rng = np.random.default_rng(7)
    C, lower, k, lo, hi, g = _qp(rng, nv=8, k=4, bucket=8)
    C[4:8] = C[0:4]  # every row twice: the active set is degenerate
    lower[4:8] = lower[0:4]
    solved, x_ref, z = _proxsuite(C, lower, lo, hi, g)
    assert solved
    assert (z[:8] < 0).any()
    z_both = z.copy()  # both copies of every active row marked active
    z_both[:4] = z_both[4:8] = np.minimum(z[:4], z[4:8])
    for x in (polish.polish(C, lower, 8, lo, hi, g, z_both), _kernel(C, lower, 8, lo, hi, g, z_both)):
        assert x is not None
        np.testing.assert_allclose(x, x_ref, atol=1e-7)


@pytest.mark.parametrize("mode", ["hcbf", "lexicographic"])
def test_the_filter_gives_the_same_answers_with_and_without_the_polish(mode):
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    on = SafetyStep(model, FilterConfig(mode=mode))
    off = SafetyStep(model, FilterConfig(mode=mode, polish=False))
    rng = np.random.default_rng(3)
    compared = 0
    for _ in range(300):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        a, b = on(q, qdot_perf, obstacles, kin=kin), off(q, qdot_perf, obstacles, kin=kin)
        lo, hi = on.bounds(q)
        assert np.all(a.qdot >= lo) and np.all(a.qdot <= hi)
        if a.stage == b.stage and a.stage in ("primary", "secondary", "last_resort"):
            np.testing.assert_allclose(a.qdot, b.qdot, atol=2e-5)
            compared += 1
    assert compared > 100


@pytest.mark.parametrize("mode", ["hcbf", "lexicographic"])
def test_guessed_active_sets_change_no_answer(mode):
    # The guesses only spare ProxSuite calls: with and without them the same stages and points
    # (both polished: the same active set gives the same point), except where a guess finds the
    # optimum of a QP ProxSuite does not solve within its cap: that stage then succeeds.
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    # Without the strict stage's deferral, which needs the guesses (its own test is in
    # test_filter_lexicographic.py): the same stages are tried in the same order.
    # The dual active-set method off in both: it would answer what the guesses leave.
    on = SafetyStep(model, FilterConfig(mode=mode, lexicographic_defer=False, dual_active_set=False))
    off = SafetyStep(model, FilterConfig(mode=mode, polish_guess=False, dual_active_set=False))
    rng = np.random.default_rng(4)
    spared = rescued = 0
    for _ in range(300):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        a, b = on(q, qdot_perf, obstacles, kin=kin), off(q, qdot_perf, obstacles, kin=kin)
        if same_or_rescued(a, b, atol=1e-6):
            rescued += 1
            continue
        spared += a.iterations < b.iterations
    assert spared > 50 and rescued < 10


def test_the_kernels_rounding_allowance_is_the_references():
    assert kernels._ROUNDING == polish.ROUNDING


def test_polish_settings_are_validated():
    with pytest.raises(ValueError, match="polish_iter"):
        HierarchicalCBFFilter(7, FilterConfig(polish_iter=0))
