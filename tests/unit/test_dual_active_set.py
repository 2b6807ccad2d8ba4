"""The dual active-set method (services/safety/dual_active_set.py) on the filter's scaled QPs.

* on random QPs (rows, box, relaxation entries without an upper bound, a pinned entry), its
  optimum is ProxSuite's high-accuracy one and passes the polish's KKT test; the compiled kernel
  takes the same steps (same status, same multipliers);
* on infeasible QPs it returns a Farkas certificate that is one (``y >= 0``, ``sum y_i C_i``
  over the box stays below ``sum y_i l_i``), and the filter's exact test accepts it;
* degenerate sets (every row twice) and the step cap (undecided, never a wrong answer);
* through the filter: the same stages and points as with ProxSuite alone, with ProxSuite left
  only what the method does not decide, and every result finite and in the box.
"""

from __future__ import annotations

import numpy as np
import proxsuite
import pytest

from services.safety import dual_active_set as das
from services.safety import kernels, polish
from services.safety.filter import FilterConfig, HierarchicalCBFFilter
from services.safety.step import SafetyStep
from shared.robot.model import RobotModel
from filter_pairs import same_or_rescued


def _qp(rng: np.random.Generator, nv: int = 9, k: int = 10, bucket: int = 16, feasible: bool = True,
        open_entries: int = 2):
    """A QP as ``filter._solve_qp`` hands it over (H = 2 I, unit rows, padding rows); the last
    ``open_entries`` entries are relaxation variables (``0 <= x``, no upper bound) that some rows
    use, and entry 0 is pinned (``lo = hi``) in one case out of four."""
    C = np.zeros((bucket, nv))
    C[:k] = rng.normal(size=(k, nv))
    C[:k, nv - open_entries:] = np.abs(C[:k, nv - open_entries:]) * (rng.random((k, open_entries)) < 0.4)
    C[:k] /= np.linalg.norm(C[:k], axis=1, keepdims=True)
    lo, hi = -rng.uniform(0.2, 2.0, nv), rng.uniform(0.2, 2.0, nv)
    lo[nv - open_entries:], hi[nv - open_entries:] = 0.0, np.inf
    if rng.random() < 0.25:
        lo[0] = hi[0] = rng.uniform(-0.1, 0.1)
    x0 = np.clip(rng.uniform(0.5 * np.maximum(lo, -2.0), 0.5 * np.minimum(hi, 2.0)), lo, hi)
    lower = np.full(bucket, -np.inf)
    lower[:k] = C[:k] @ x0 + rng.uniform(-0.3, 0.3, k)
    if not feasible:
        C[:k, nv - open_entries:] = 0.0  # the strict rows only: no relaxation can help
        C[:k] /= np.linalg.norm(C[:k], axis=1, keepdims=True)
        lower[:k] = C[:k] @ x0 + 5.0
    g = rng.normal(scale=3.0, size=nv)
    return C, lower, k, lo, hi, g


def _both(C, lower, k, lo, hi, g, steps=das.STEPS, start=None):
    nv = g.shape[0]
    z_ref, z_fast = np.zeros(C.shape[0] + nv), np.full(C.shape[0] + nv, np.nan)
    if start is not None:  # the warm start: ``z`` marks it on entry
        z_ref[:], z_fast[:] = start, start
    status = das.solve(C, lower, k, lo, hi, g, z_ref, steps, start is not None)
    fast = kernels.dual_active_set(C, lower, k, lo, hi, g, steps, das.VIOLATION_TOLERANCE,
                                   das.DEPENDENT_TOLERANCE, das.RATE_TOLERANCE, z_fast, start is not None)
    assert fast == status
    if status != das.UNDECIDED:
        np.testing.assert_allclose(z_fast, z_ref, rtol=1e-9, atol=1e-12)
    return status, z_ref


def _feasible(C, lower, k, lo, hi) -> bool:
    """An LP (HiGHS) decides whether the rows and the box have a common point."""
    from scipy.optimize import linprog

    nv = C.shape[1]
    res = linprog(np.zeros(nv), A_ub=-C[:k], b_ub=-lower[:k], bounds=list(zip(lo, np.where(np.isinf(hi), None, hi))),
                  method="highs")
    return res.status == 0


def _proxsuite(C, lower, lo, hi, g):
    bucket, nv = C.shape
    qp = proxsuite.proxqp.dense.QP(nv, 0, bucket, True)
    s = qp.settings
    s.eps_abs, s.eps_rel, s.max_iter, s.verbose = 1e-11, 0.0, 5_000, False
    qp.init(2.0 * np.eye(nv), g, None, None, C, lower, np.full(bucket, np.inf), lo, hi, compute_preconditioner=False)
    qp.solve()
    return qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED, np.array(qp.results.x)


@pytest.mark.parametrize("seed", range(60))
def test_the_optimum_is_proxsuites_and_passes_the_kkt_test(seed):
    rng = np.random.default_rng(seed)
    C, lower, k, lo, hi, g = _qp(rng, nv=int(rng.integers(4, 12)), k=int(rng.integers(1, 17)))
    status, z = _both(C, lower, k, lo, hi, g)
    if not _feasible(C, lower, k, lo, hi):  # a random draw may be infeasible: then the method must say so
        assert status == das.INFEASIBLE
        return
    solved, x_ref = _proxsuite(C, lower, lo, hi, g)
    assert solved and status == das.OPTIMAL
    x = polish.polish(C, lower, k, lo, hi, g, z)
    assert x is not None
    # The same point (ProxSuite's to its accuracy near degenerate optima), feasible, no worse.
    np.testing.assert_allclose(x, x_ref, atol=1e-5)
    assert (C[:k] @ x >= lower[:k] - 1e-9).all() and (x >= lo).all() and (x <= hi).all()
    assert x @ x + g @ x <= x_ref @ x_ref + g @ x_ref + 1e-9
    # Its multipliers have ProxSuite's signs: rows and lower bounds negative, upper bounds positive.
    assert (z[:k] <= 0).all()


def _certificate_holds(C, lower, k, lo, hi, z) -> bool:
    y = -z[:k]
    s = C[:k].T @ y
    reach = sum(v * (hi[j] if v > 0 else lo[j]) for j, v in enumerate(s) if v != 0.0)
    return bool((y >= 0).all() and y.any() and reach < y @ lower[:k] - 1e-9)


@pytest.mark.parametrize("seed", range(30))
def test_an_infeasible_qp_gets_a_farkas_certificate(seed):
    rng = np.random.default_rng(1000 + seed)
    C, lower, k, lo, hi, g = _qp(rng, nv=7, k=int(rng.integers(3, 13)), feasible=False)
    status, z = _both(C, lower, k, lo, hi, g)
    assert status == das.INFEASIBLE
    assert _certificate_holds(C, lower, k, lo, hi, z)
    assert polish.polish(C, lower, k, lo, hi, g, z) is None


def test_three_rows_infeasible_together_only():
    # Any two hold in the box, the three do not: a three-row certificate.
    d = np.array([[np.cos(a), np.sin(a), 0.0] for a in (0.0, 2 * np.pi / 3, 4 * np.pi / 3)])
    C = np.zeros((4, 3))
    C[:3] = d
    lower = np.array([0.3, 0.3, 0.3, -np.inf])
    lo, hi, g = -np.ones(3), np.ones(3), np.zeros(3)
    status, z = _both(C, lower, 3, lo, hi, g)
    assert status == das.INFEASIBLE
    assert _certificate_holds(C, lower, 3, lo, hi, z) and (z[:3] < 0).all()


def test_every_row_twice_still_gives_the_optimum():
    rng = np.random.default_rng(7)
    C, lower, k, lo, hi, g = _qp(rng, nv=8, k=6, bucket=16)
    C[6:12], lower[6:12] = C[:6], lower[:6]
    solved, x_ref = _proxsuite(C, lower, lo, hi, g)
    assert solved
    status, z = _both(C, lower, 12, lo, hi, g)
    assert status == das.OPTIMAL
    np.testing.assert_allclose(polish.polish(C, lower, 12, lo, hi, g, z), x_ref, atol=1e-7)


def test_past_the_step_cap_it_decides_nothing():
    rng = np.random.default_rng(3)
    C, lower, k, lo, hi, g = _qp(rng, nv=9, k=14)
    status, z = _both(C, lower, k, lo, hi, g)
    assert status == das.OPTIMAL
    assert _both(C, lower, k, lo, hi, g, steps=1)[0] == das.UNDECIDED


def test_no_constraint_violated_at_the_start_is_the_unconstrained_optimum():
    C, lower = np.zeros((4, 3)), np.full(4, -np.inf)
    C[0] = [1.0, 0.0, 0.0]
    lower[0] = -5.0
    g = np.array([0.2, -0.4, 0.1])
    status, z = _both(C, lower, 1, -np.ones(3), np.ones(3), g)
    assert status == das.OPTIMAL and not z.any()
    np.testing.assert_array_equal(polish.polish(C, lower, 1, -np.ones(3), np.ones(3), g, z), -g / 2)


# -- the warm start ------------------------------------------------------------------------

def _sub_start(C, lower, k, lo, hi, g, rng):
    """A dual-feasible start (module doc, "Warm start"): the optimum's set of the QP without some
    of its rows (a working-set round's previous QP), or None if that QP is not solved."""
    keep = rng.random(k) < 0.6
    lower_sub = np.where(np.arange(C.shape[0]) < k, np.where(np.resize(keep, C.shape[0]), lower, -np.inf), lower)
    z = np.zeros(C.shape[0] + g.shape[0])
    return z if das.solve(C, lower_sub, k, lo, hi, g, z) == das.OPTIMAL else None


@pytest.mark.parametrize("seed", range(40))
def test_a_warm_start_reaches_the_cold_starts_answer(seed):
    # From the optimum of the QP with fewer rows (dual feasible), and from random marks (often
    # not: then the cold start): the same status, the same polished optimum, the kernel's steps
    # the reference's.
    rng = np.random.default_rng(3000 + seed)
    feasible = seed % 4 != 3
    C, lower, k, lo, hi, g = _qp(rng, nv=int(rng.integers(4, 12)), k=int(rng.integers(2, 17)), feasible=feasible)
    status, z = _both(C, lower, k, lo, hi, g)
    marks = rng.choice([-1.0, 0.0, 0.0, 1.0], C.shape[0] + g.shape[0])
    starts = [s for s in (_sub_start(C, lower, k, lo, hi, g, rng), marks) if s is not None]
    for start in starts:
        got, z_warm = _both(C, lower, k, lo, hi, g, start=start)
        assert got == status
        if status == das.OPTIMAL:
            np.testing.assert_allclose(polish.polish(C, lower, k, lo, hi, g, z_warm),
                                       polish.polish(C, lower, k, lo, hi, g, z), atol=1e-9)
        elif not feasible:  # (a relaxation entry's infinite bound leaves the row-only test out)
            assert _certificate_holds(C, lower, k, lo, hi, z_warm)


def test_a_warm_start_at_the_optimum_decides_the_qp_in_no_step():
    decided = 0
    for seed in range(30):
        rng = np.random.default_rng(4000 + seed)
        C, lower, k, lo, hi, g = _qp(rng, nv=8, k=12)
        status, z = _both(C, lower, k, lo, hi, g)
        if status != das.OPTIMAL or not z.any():
            continue  # infeasible, or the unconstrained optimum: no set to start from
        assert _both(C, lower, k, lo, hi, g, steps=0)[0] == das.UNDECIDED  # cold: a step per active constraint
        got, z_warm = _both(C, lower, k, lo, hi, g, steps=0, start=z)
        assert got == das.OPTIMAL
        np.testing.assert_allclose(z_warm, z, rtol=1e-9, atol=1e-12)
        decided += 1
    assert decided >= 10


def test_a_start_that_is_not_dual_feasible_is_the_cold_start():
    # One row x_0 >= 1 and g pulling x_0 above it: held as an equality its multiplier is
    # negative, so the start is refused and every step is the cold start's, bit for bit.
    C, lower = np.zeros((4, 3)), np.full(4, -np.inf)
    C[0] = [1.0, 0.0, 0.0]
    lower[0] = 1.0
    lo, hi, g = -np.full(3, 5.0), np.full(3, 5.0), np.array([-4.0, 0.3, -0.2])
    start = np.zeros(7)
    start[0] = -1.0
    normals, bounds, slot, sign = das._constraints(C, lower, 1, lo, hi)
    assert das._warm_start(normals, bounds, slot, sign, g, start, np.zeros((3, 3)), np.zeros((3, 3))) is None
    cold = np.zeros(7)
    assert das.solve(C, lower, 1, lo, hi, g, cold) == das.OPTIMAL
    for solve in (lambda z: das.solve(C, lower, 1, lo, hi, g, z, das.STEPS, True),
                  lambda z: kernels.dual_active_set(C, lower, 1, lo, hi, g, das.STEPS, das.VIOLATION_TOLERANCE,
                                                    das.DEPENDENT_TOLERANCE, das.RATE_TOLERANCE, z, True)):
        z = start.copy()
        assert solve(z) == das.OPTIMAL
        np.testing.assert_array_equal(z, cold)
    np.testing.assert_allclose(polish.polish(C, lower, 1, lo, hi, g, cold), -g / 2)  # x_0 = 2 >= 1: inactive


def test_a_dependent_constraint_of_the_start_is_left_out():
    # Row 1 is row 0 again: the start holds it once, and the answer is the cold start's.
    rng = np.random.default_rng(11)
    C, lower, k, lo, hi, g = _qp(rng, nv=6, k=5, bucket=8)
    C[5], lower[5] = C[0], lower[0]
    status, z = _both(C, lower, 6, lo, hi, g)
    start = z.copy()
    start[0] = start[5] = -1.0
    normals, bounds, slot, sign = das._constraints(C, lower, 6, lo, hi)
    Q, R = np.zeros((6, 6)), np.zeros((6, 6))
    held = das._warm_start(normals, bounds, slot, sign, g, start, Q, R)
    if held is not None:
        rows = [slot[c] for c in held[1] if slot[c] < 8]
        assert not (0 in rows and 5 in rows)
    got, z_warm = _both(C, lower, 6, lo, hi, g, start=start)
    assert got == status
    if status == das.OPTIMAL:
        np.testing.assert_allclose(polish.polish(C, lower, 6, lo, hi, g, z_warm),
                                   polish.polish(C, lower, 6, lo, hi, g, z), atol=1e-9)


def test_the_kernels_start_tolerance_is_the_references():
    assert kernels._START_TOLERANCE == das.START_TOLERANCE


# -- through the filter ----------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["hcbf", "lexicographic"])
def test_the_filter_gives_proxsuites_answers_without_its_solves(mode):
    # Random arm states, without the guesses (so that every QP reaches the method): with the
    # method and without it (ProxSuite solves every QP), the same stages and points, except where
    # ProxSuite does not solve a QP within its cap that the method answers: that stage then
    # succeeds (as with the guesses).
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    on = SafetyStep(model, FilterConfig(mode=mode, polish_guess=False))
    off = SafetyStep(model, FilterConfig(mode=mode, polish_guess=False, dual_active_set=False))
    rng = np.random.default_rng(21)
    answered = spared = rescued = 0
    for _ in range(300):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        a, b = on(q, qdot_perf, obstacles, kin=kin), off(q, qdot_perf, obstacles, kin=kin)
        assert np.isfinite(a.qdot).all() and a.guessed == 0 and a.dual <= a.qps
        answered += a.dual
        spared += a.iterations < b.iterations
        # (ProxSuite's answers are polished too; one that ends at an unconverged feasible iterate,
        # within the stage's tests but off its optimum, would differ: not in these states.)
        rescued += same_or_rescued(a, b, atol=1e-6)
    assert answered > 30 and spared > 20 and rescued < 10, (answered, spared, rescued)


def test_an_undecided_qp_goes_to_proxsuite(monkeypatch):
    # Past its step cap the method decides nothing: ProxSuite solves the QP, same answer. (From
    # the cold start: a warm start that is already a QP's optimum decides it in no step.)
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    cold = FilterConfig(mode="lexicographic", dual_warm_start=False)
    free = SafetyStep(model, cold)
    rng = np.random.default_rng(5)
    states = [_random_state(rng, model, 3) for _ in range(120)]
    reference = [free(q, qdot_perf, obs, kin=kin) for q, kin, qdot_perf, obs in states]
    monkeypatch.setattr(das, "STEPS", 0)  # a filter takes the solvers' constants when it is built
    capped = SafetyStep(model, cold)
    iterations = 0
    for (q, kin, qdot_perf, obs), ref in zip(states, reference):
        res = capped(q, qdot_perf, obs, kin=kin)
        assert res.dual == 0
        iterations += res.iterations
        if res.attempts == ref.attempts:
            np.testing.assert_allclose(res.qdot, ref.qdot, atol=1e-6)
    assert iterations > 0


@pytest.mark.skipif(not kernels.ENABLED, reason="the hand-over is the kernel path's (HCBF_KERNELS=0 or no numba)")
def test_a_qp_handed_to_proxsuite_is_not_tried_twice(monkeypatch):
    # kernels.working_set hands a QP it cannot decide to the Python loop, which then goes straight
    # to ProxSuite: its fill only, without the guesses and the dual method the kernel just ran.
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    # (The cold start: a warm start already at a QP's optimum would decide it in no step.)
    config = FilterConfig(mode="lexicographic", polish_guess=False, dual_warm_start=False)
    step = SafetyStep(model, config)
    rng = np.random.default_rng(5)
    states = [_random_state(rng, model, 3) for _ in range(60)]
    reference = [step(q, qdot_perf, obs, kin=kin) for q, kin, qdot_perf, obs in states]
    monkeypatch.setattr(das, "STEPS", 0)  # the dual method decides nothing: every QP is handed over
    step = SafetyStep(model, config)  # (built with it)
    answer_qp = kernels.answer_qp
    calls = []

    def spy(*args):
        calls.append((args[17], args[18]))  # (guess, dual)
        return answer_qp(*args)

    monkeypatch.setattr(kernels, "answer_qp", spy)
    for (q, kin, qdot_perf, obs), ref in zip(states, reference):
        res = step(q, qdot_perf, obs, kin=kin)
        assert res.dual == 0
        if res.attempts == ref.attempts:
            np.testing.assert_allclose(res.qdot, ref.qdot, atol=1e-6)
    assert calls.count((False, kernels.DUAL_OFF)) > 10  # each handed-over round: the fill only
    assert set(calls) <= {(False, kernels.DUAL_OFF), (False, kernels.DUAL_COLD)}  # later rounds try again


def test_the_numpy_reference_takes_the_kernels_path():
    # The NumPy reference of the filter (HCBF_KERNELS=0) reaches the same answers with the method.
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    fast = SafetyStep(model, FilterConfig(mode="lexicographic"))
    ref = SafetyStep(model, FilterConfig(mode="lexicographic"))
    ref.filter.use_kernels = False
    rng = np.random.default_rng(9)
    answered = 0
    for _ in range(150):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        a, b = fast(q, qdot_perf, obstacles, kin=kin), ref(q, qdot_perf, obstacles, kin=kin)
        assert (a.stage, a.status, a.attempts, a.dual) == (b.stage, b.status, b.attempts, b.dual)
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-8)
        answered += a.dual
    assert answered > 10


@pytest.mark.parametrize("mode", ["hcbf", "lexicographic"])
def test_the_warm_start_gives_the_cold_starts_answers_with_fewer_guesses(mode):
    # With the warm start (the default) and without it: the same stages and points. Only the
    # lexicographic passes may differ in how they reach them: a stage certified one pass later
    # (an extra ``lex<k>:lp`` pass) from an answer that differs in rounding only. The warm start
    # answers QPs the guesses answered before (fewer guesses, more dual answers).
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    warm = SafetyStep(model, FilterConfig(mode=mode))
    cold = SafetyStep(model, FilterConfig(mode=mode, dual_warm_start=False))
    rng = np.random.default_rng(21)
    guessed = dual = guessed_cold = dual_cold = other_passes = 0
    for _ in range(250):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        a, b = warm(q, qdot_perf, obstacles, kin=kin), cold(q, qdot_perf, obstacles, kin=kin)
        assert np.isfinite(a.qdot).all()
        assert (a.stage, a.status) == (b.stage, b.status)
        if a.attempts != b.attempts:
            other_passes += 1
            assert [t for t in a.attempts if not t.endswith(":lp")] == [t for t in b.attempts if not t.endswith(":lp")]
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-6)
        guessed, dual = guessed + a.guessed, dual + a.dual
        guessed_cold, dual_cold = guessed_cold + b.guessed, dual_cold + b.dual
    assert other_passes <= 3
    assert guessed < guessed_cold and dual > dual_cold, (guessed, guessed_cold, dual, dual_cold)


def test_the_setting_is_validated_and_off_leaves_proxsuite():
    filt = HierarchicalCBFFilter(3, FilterConfig(dual_active_set=False))
    assert filt.config.dual_active_set is False


def test_a_staged_qp_with_huge_multipliers_is_decided_without_proxsuite():
    # Bench state 1412 of paper_active: a lex2 QP whose multipliers are ~1e8 (the 1e6 stage
    # weight). Its optimum's active rows hold only to ~1e-8 in floating point, which the KKT
    # test's absolute 1e-9 refused in the kernel (not in the reference, whose sums run in another
    # order); with the rounding allowance (polish.ROUNDING) both accept it, and the stage is
    # solved instead of ending lexicographic_partial after ProxSuite's full cap.
    from hcbf.bench.filter import all_cases, build

    case = next(c for c in all_cases() if c.label == "paper_active")
    step, states = build(case, 1413, 0)
    res = step(*states[1412])
    assert (res.stage, res.iterations) == ("lexicographic", 0), (res.stage, res.attempts)
    step.filter.use_kernels = False
    ref = step(*states[1412])
    assert (ref.stage, ref.attempts) == (res.stage, res.attempts)
    np.testing.assert_allclose(ref.qdot, res.qdot, atol=1e-7)
