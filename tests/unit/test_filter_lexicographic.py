"""The ``lexicographic`` filter mode, checked against independent LPs (scipy HiGHS).

Properties (hypothesis, derandomized), on the FR3 with random body spheres at levels 0-2:

* always: output finite and inside the box; environment-free level 0 never relaxed when an LP
  finds it feasible;
* level by level: the largest violation of level 1 is the LP minimum given level 0 (within the
  mode's tolerance), and that of level 2 the LP minimum given level 0 and level 1 held at its
  optimum (+ tolerance);
* it never gives up level 1 by more than the paper's weighted filter (``hcbf``) does, beyond the
  level's tolerance ``tol_1 = lexicographic_tolerance + 1e-3 delta_1*`` (the filter may spend
  ``tol_1`` of level 1 on level 2: ``services/safety/filter.py``);
* with nothing to relax (Eq. 14 feasible) it is the plain CBF's answer.

"Derandomized" fixes the examples for one set of loaded modules only: Hypothesis (6.177 here)
also draws constants it finds in the project's imported non-test modules, so
running a file alone and in the whole suite can test different examples. Every example must
pass either way (a selection that imported ``hcbf.bench.filter`` found the ``tol_1`` case above).

Plus hand-made cases: the staged answer where the weighted one relaxes a hand it could keep; a
failing later stage keeps the earlier answer (status ``degraded``); caps; environment rows.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from services.safety.barrier import SphereObstacles
from services.safety.environment import EnvironmentRows
from services.safety.filter import STATUSES, FilterConfig, HierarchicalCBFFilter
from services.safety.params import filter_config
from services.safety.step import SafetyStep
from shared.robot.model import RobotModel

optimize = pytest.importorskip("scipy.optimize")

SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
TOL = 1e-5
MODEL = RobotModel()
N = MODEL.n
LEX = SafetyStep(MODEL, FilterConfig(mode="lexicographic"))
HCBF = SafetyStep(MODEL, FilterConfig(mode="hcbf"))
CBF = SafetyStep(MODEL, FilterConfig(mode="cbf"))
LEX_TOL = FilterConfig().lexicographic_tolerance

unit = st.floats(0.0, 1.0, allow_nan=False)
sym = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def scenarios(draw):
    """A configuration, 2-4 body spheres (levels 0-2) close to robot spheres, a command."""
    qfrac = np.array(draw(st.lists(st.floats(0.05, 0.95), min_size=N, max_size=N)))
    q = MODEL.q_min + qfrac * (MODEL.q_max - MODEL.q_min)
    kin = MODEL.compute(q)
    k = draw(st.integers(2, 4))
    pos, vel, radii, prio = [], [], [], []
    for i in range(k):
        j = draw(st.integers(0, len(kin.sphere_radii) - 1))
        d = np.array(draw(st.lists(sym, min_size=3, max_size=3)))
        d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-3 else np.array([1.0, 0.0, 0.0])
        r = draw(st.floats(0.03, 0.12))
        gap = draw(st.floats(0.0, 0.15))
        pos.append(kin.sphere_positions[j] + d * (kin.sphere_radii[j] + r + gap))
        vel.append(-d * 0.5 * draw(unit))
        radii.append(r)
        prio.append(i if i < 3 else draw(st.integers(0, 2)))
    obs = SphereObstacles(np.array(pos), np.array(vel), np.array(radii), np.array(prio))
    qdot_perf = MODEL.v_max * np.array(draw(st.lists(sym, min_size=N, max_size=N)))
    return q, kin, obs, qdot_perf


def min_violation(C, lower, level, lo, hi, target: int, caps: dict[int, float]) -> float:
    """LP: the smallest t >= 0 with level-0 rows strict, level j rows violated by <= caps[j],
    level ``target`` rows violated by <= t, other levels ignored; inf if infeasible."""
    n = C.shape[1]
    A, b = [], []
    for r in range(C.shape[0]):
        lv = int(level[r])
        if lv == 0:
            A.append(np.r_[-C[r], 0.0]); b.append(-lower[r])
        elif lv in caps:
            A.append(np.r_[-C[r], 0.0]); b.append(-lower[r] + caps[lv])
        elif lv == target:
            A.append(np.r_[-C[r], -1.0]); b.append(-lower[r])
    if not A:
        return 0.0
    res = optimize.linprog(np.r_[np.zeros(n), 1.0], A_ub=np.array(A), b_ub=np.array(b),
                           bounds=list(zip(lo, hi)) + [(0.0, None)], method="highs")
    return float(res.x[-1]) if res.status == 0 else np.inf


def strict_margin(C, lower, lo, hi) -> float:
    """max s (<= 1) with C qdot >= lower + s inside the box; -inf if the LP fails."""
    if C.shape[0] == 0:
        return 1.0
    n = C.shape[1]
    res = optimize.linprog(np.r_[np.zeros(n), -1.0], A_ub=np.hstack([-C, np.ones((C.shape[0], 1))]), b_ub=-lower,
                           bounds=list(zip(lo, hi)) + [(None, 1.0)], method="highs")
    return -res.fun if res.status == 0 else -np.inf


def violation(C, lower, level, qdot, lv) -> float:
    sel = level == lv
    return float(max(0.0, (lower[sel] - C[sel] @ qdot).max())) if sel.any() else 0.0


@settings(max_examples=80, **SETTINGS)
@given(scenarios())
def test_stage_lower_bound_never_exceeds_the_stage_lp_optimum(scenario):
    # The certificate that ends a stage's re-centred passes (filter._stage_lower_bound) is a
    # weak-duality bound: never above the stage's LP optimum (its levels' caps as posed).
    q, kin, obs, qdot_perf = scenario
    step = SafetyStep(MODEL, FilterConfig(mode="lexicographic"))
    filt = step.filter
    filt.compiled_lexicographic = False  # the Python driver, whose bound calls are recorded
    seen = []
    bound_of = filt._stage_lower_bound
    solve = filt._solve_working_set
    last = []  # the last working-set answer: the pass a bound is taken after

    def answer(*args):
        out = solve(*args)
        last[:] = [out[0]]
        return out

    def record(problem, rows, lo, hi):
        bound = bound_of(problem, rows, lo, hi)
        filt.use_kernels = False  # the NumPy reference gives the kernel's bound
        try:
            assert bound_of(problem, rows, lo, hi) == pytest.approx(bound, rel=1e-9, abs=1e-12)
        finally:
            filt.use_kernels = True
        seen.append((problem, rows, lo, hi, bound, last[0].copy()))
        return bound

    filt._solve_working_set = answer
    filt._stage_lower_bound = record
    step(q, qdot_perf, obs, kin=kin)
    _, level = step.cycle_rows(kin.geometry, obs)
    for problem, rows, lo, hi, bound, start in seen:
        use = problem.active & (rows.lower > -np.inf)
        groups = problem.group_of_row
        caps = {int(level[r]): float(problem.group_cap[groups[r]]) for r in np.flatnonzero(use & (groups >= 0))
                if groups[r] != problem.stage_group}
        target = {int(level[r]) for r in np.flatnonzero(use & (groups == problem.stage_group))}
        assert len(target) == 1
        strict = use & (groups < 0)
        lv = np.where(strict, 0, level)  # the LP's strict class: environment, level 0, kept levels
        k = target.pop()
        d = min_violation(rows.C[use], rows.lower[use], lv[use], lo, hi, k, caps)
        event("bound > 0" if bound > 0 else "bound 0")
        assert bound <= d + 1e-7, (bound, d)
        # The exact LP point a stage the passes do not certify is re-centred at: in the box, the
        # strict rows hold, the fixed levels within their caps, its own level at the optimum. By
        # the LP kernel from the stage's pass, and by HiGHS (the NumPy path's, the reference).
        for kernel in (True, False):
            filt.use_kernels = kernel
            try:
                q_lp = filt._stage_lp_point(problem, rows, lo, hi, start)
            finally:
                filt.use_kernels = True
            assert q_lp is not None and np.all(q_lp >= lo) and np.all(q_lp <= hi)
            # (The kernel's rows may be looser by the start's own shortfall: the check tolerance.)
            slack = filt.config.check_tolerance if kernel else 1e-7
            short = rows.lower[use] - rows.C[use] @ q_lp
            assert (short[lv[use] == 0] <= slack).all()
            for level_j, cap in caps.items():
                assert (short[lv[use] == level_j] <= cap + slack).all()
            assert max(0.0, short[lv[use] == k].max()) == pytest.approx(d, abs=slack)


@settings(max_examples=120, **SETTINGS)
@given(scenarios())
def test_lexicographic_levels_match_the_lp_optimum_level_by_level(scenario):
    q, kin, obs, qdot_perf = scenario
    rows, level = LEX.cycle_rows(kin.geometry, obs)
    # Rows no joint can change never constrain the filter (barrier module doc): not the LP either.
    C, lower, level = rows.C[rows.actuated], rows.lower[rows.actuated], level[rows.actuated]
    lo, hi = MODEL.velocity_bounds(q)
    res = LEX(q, qdot_perf, obs, kin=kin)
    event(f"{res.stage}/{res.status}")
    assert res.status in STATUSES
    assert np.all(np.isfinite(res.qdot)) and np.all(res.qdot >= lo) and np.all(res.qdot <= hi)
    strict = level == 0
    margin = strict_margin(C[strict], lower[strict], lo, hi)
    if abs(margin) < 1e-4:
        event("level 0 marginal")
        return  # too close to call by either solver's tolerance
    d1 = min_violation(C, lower, level, lo, hi, 1, {})
    if margin < 0:
        # Level 0 infeasible: the hcbf fallback chain, never claimed ok/relaxed.
        slack = (C[strict] @ res.qdot - lower[strict]).min()
        assert res.stage in ("primary", "secondary", "last_resort", "stop"), (margin, slack, res.attempts)
        assert res.status in ("degraded", "infeasible"), res.attempts
        return
    # A stage that does not converge within its cap keeps the earlier stages' answer (rare:
    # near-singular configurations); the guarantees below then hold for the stages it completed.
    assert res.stage in ("fast", "primary", "lexicographic", "lexicographic_partial"), res.attempts
    if res.stage == "primary" and "lex1:not-solved" in res.attempts:
        # The first staged solve did not converge: the weighted problem, level 0 still strict.
        event("weighted")
        assert res.status == "degraded"
        assert (C[strict] @ res.qdot - lower[strict]).min() >= -TOL
        return
    if res.stage == "lexicographic_partial":
        event("partial")
        assert res.status == "degraded"
        assert (C[strict] @ res.qdot - lower[strict]).min() >= -TOL
        if "lex1:solved" in res.attempts:
            assert violation(C, lower, level, res.qdot, 1) <= d1 + 2 * LEX_TOL + 2e-3 * d1 + 1e-6
        return
    assert res.status in ("ok", "relaxed")
    assert not strict.any() or (C[strict] @ res.qdot - lower[strict]).min() >= -TOL
    v1 = violation(C, lower, level, res.qdot, 1)
    assert v1 <= d1 + 3 * LEX_TOL + 5e-3 * d1 + 1e-6, (v1, d1, res.attempts)
    # Level 2 given level 1 within the tolerance of its optimum (the stages reach each optimum
    # within the tolerance plus the O(mu) left by the regulariser after their certified passes:
    # services/safety/filter.py). A level 1 the answer keeps exactly was kept strict (the filter
    # does not spend the tolerance on a level it can keep): level 2 is then compared with the LP
    # that keeps it too.
    cap1 = 0.0 if v1 <= 1e-6 else d1 + LEX_TOL + 1e-3 * d1
    d2 = min_violation(C, lower, level, lo, hi, 2, {1: cap1})
    v2 = violation(C, lower, level, res.qdot, 2)
    assert v2 <= d2 + 3 * LEX_TOL + 5e-3 * d2 + 1e-6, (v2, d2, v1, d1, res.attempts)
    # Never gives up level 1 by more than the weighted filter does.
    hc = HCBF(q, qdot_perf, obs, kin=kin)
    if hc.stage in ("fast", "primary"):
        assert v1 <= violation(C, lower, level, hc.qdot, 1) + 2 * LEX_TOL + 1e-3 * d1 + 1e-6


@settings(max_examples=80, **SETTINGS)
@given(scenarios())
def test_lexicographic_is_the_plain_cbf_when_nothing_needs_relaxing(scenario):
    q, kin, obs, qdot_perf = scenario
    cb = CBF(q, qdot_perf, obs, kin=kin)
    if cb.stage not in ("fast", "primary"):
        event("eq14 infeasible")
        return
    lex = LEX(q, qdot_perf, obs, kin=kin)
    assert lex.stage == cb.stage and lex.status == cb.status == "ok"
    np.testing.assert_allclose(lex.qdot, cb.qdot, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# a point robot (J = I): rows written by hand
# ---------------------------------------------------------------------------------------------

P = np.zeros((1, 3))
J = np.eye(3)[None]
R = np.array([0.05])
VELOCITY_LEVEL = dict(acceleration_aware={}, epsilon=0.0)


def point_obstacles(pos, vel, prio, radius=0.05):
    return SphereObstacles(np.array(pos, float), np.array(vel, float), np.full(len(pos), radius), np.array(prio))


def test_lexicographic_keeps_the_hand_the_weighted_filter_gives_up():
    # A hand (level 1) at +x approaching at 0.3 m/s: row  -qx >= -h + 0.3 with h = 0.1 -> qx <= -0.2.
    # The task pulls +x at 0.5 m/s. Keeping the hand is feasible (qx = -0.2).
    obs = point_obstacles([[0.2, 0, 0]], [[-0.3, 0, 0]], [1])
    perf = np.array([0.5, 0.0, 0.0])
    box = np.ones(3)
    hc = HierarchicalCBFFilter(3, FilterConfig(mode="hcbf", **VELOCITY_LEVEL)).solve(perf, P, J, R, obs, -box, box)
    lex = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **VELOCITY_LEVEL)).solve(perf, P, J, R, obs, -box, box)
    # Weighted (beta 500, w 200): delta = 0.7 * 200 / 700 = 0.2, qx = 0.0: the hand is let in.
    assert hc.status == "relaxed" and hc.deltas[1] == pytest.approx(0.2, abs=1e-4)
    assert lex.status == "ok" and lex.stage == "primary", lex.attempts
    assert lex.qdot[0] == pytest.approx(-0.2, abs=1e-4) and lex.deltas[1] <= 1e-6


def test_lexicographic_relaxes_only_what_the_head_forces():
    # Head (level 0) at -x demanding qx >= 0.4; hand (level 1) at +x demanding qx <= -0.2;
    # a second hand (level 2) at +y demanding qy <= -0.1 (compatible with everything).
    obs = point_obstacles([[-0.2, 0, 0], [0.2, 0, 0], [0, 0.2, 0]], [[0.5, 0, 0], [-0.3, 0, 0], [0, -0.2, 0]],
                          [0, 1, 2])
    box = np.ones(3)
    f = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **VELOCITY_LEVEL))
    res = f.solve(np.array([0.0, 0.5, 0.3]), P, J, R, obs, -box, box)
    assert res.stage == "lexicographic" and res.status == "relaxed", res.attempts
    assert res.attempts[:2] == ["primary:not-solved", "lex1:solved"]
    assert res.qdot[0] == pytest.approx(0.4, abs=1e-4)  # head row active
    assert res.deltas[0] <= 1e-6
    assert res.deltas[1] == pytest.approx(0.6, abs=1e-3)  # the smallest the head allows
    assert res.deltas[2] <= 1e-6  # level 2 kept
    assert res.qdot[1] == pytest.approx(-0.1, abs=1e-4)  # tracking as close as level 2 allows
    assert res.qdot[2] == pytest.approx(0.3, abs=1e-4)  # untouched direction


def test_failing_later_stage_keeps_the_earlier_answer(monkeypatch):
    obs = point_obstacles([[-0.2, 0, 0], [0.2, 0, 0], [0, 0.2, 0]], [[0.5, 0, 0], [-0.3, 0, 0], [0, -0.6, 0]],
                          [0, 1, 2])
    box = np.ones(3)
    f = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **VELOCITY_LEVEL))
    f.compiled_lexicographic = False  # the Python driver, whose stage solves are patched
    real = f._solve_working_set

    def failing_after_lex1(problem, *args):
        if problem.stage in ("lex2", "tracking"):
            return np.full(3, np.nan), False, 1, 0
        return real(problem, *args)

    monkeypatch.setattr(f, "_solve_working_set", failing_after_lex1)
    res = f.solve(np.array([0.0, 0.5, 0.3]), P, J, R, obs, -box, box)
    assert res.stage == "lexicographic_partial" and res.status == "degraded", res.attempts
    assert res.attempts == ["primary:not-solved", "lex1:solved", "lex2:not-solved"]
    assert np.all(np.isfinite(res.qdot)) and np.all(np.abs(res.qdot) <= 1.0)
    assert res.qdot[0] == pytest.approx(0.4, abs=1e-4)  # the head still held
    assert res.deltas[1] == pytest.approx(0.6, abs=1e-3)  # level 1 at its optimum


@pytest.mark.parametrize("levels", [[0, 0, 1], [0, 0]])
def test_weighted_primary_is_skipped_when_it_is_known_to_fail(levels):
    # qx >= 0.9 and qx <= -0.5: level 0 infeasible, which lex1 proves (its strict rows are the
    # weighted primary's); without a relaxed level the weighted primary is the
    # strict stage already tried. Either way it is skipped, and the chain goes on as before.
    pos, vel = [[-0.2, 0, 0], [0.2, 0, 0], [0, 0.2, 0]], [[1.0, 0, 0], [-0.6, 0, 0], [0, 0, 0]]
    obs = point_obstacles(pos[:len(levels)], vel[:len(levels)], levels)
    box = np.ones(3)
    lex = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **VELOCITY_LEVEL))
    res = lex.solve(np.zeros(3), P, J, R, obs, -box, box)
    expected = ["primary:not-solved", "lex1:not-solved", "primary:skipped"] if 1 in levels else \
        ["primary:not-solved", "primary:skipped"]
    assert res.attempts[:len(expected)] == expected
    assert res.stage == "secondary" and res.status == "degraded", res.attempts
    # The weighted chain's answer from its secondary stage on: the same point.
    hcbf = HierarchicalCBFFilter(3, FilterConfig(mode="hcbf", **VELOCITY_LEVEL)).solve(
        np.zeros(3), P, J, R, obs, -box, box)
    assert hcbf.attempts == ["primary:not-solved", "secondary:solved"]
    np.testing.assert_allclose(res.qdot, hcbf.qdot, atol=1e-9)


def test_level_zero_infeasible_runs_the_fallback_chain():
    # Two heads squeezing: qx >= 0.9 and qx <= -0.9 cannot both hold.
    obs = point_obstacles([[-0.2, 0, 0], [0.2, 0, 0], [0, 0.2, 0]], [[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 0]], [0, 0, 1])
    box = np.ones(3)
    res = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **VELOCITY_LEVEL)).solve(
        np.zeros(3), P, J, R, obs, -box, box)
    assert res.stage in ("secondary", "last_resort") and res.status in ("degraded", "infeasible"), res.attempts
    # The pairwise test proves the two head rows infeasible together (ProxSuite's multipliers
    # stay 0 on this symmetric pair: no Farkas proof from them); the weighted primary, whose
    # strict rows they are too, is skipped.
    assert res.attempts[:3] == ["primary:not-solved", "lex1:not-solved", "primary:skipped"]
    assert np.all(np.abs(res.qdot) <= 1.0)


def test_cap_that_cannot_hold_is_solved_uncapped_and_reported():
    # Hand (level 1) cap 0.1 but the head forces a violation of 0.6: the stage is re-solved uncapped.
    obs = point_obstacles([[-0.2, 0, 0], [0.2, 0, 0]], [[0.5, 0, 0], [-0.3, 0, 0]], [0, 1])
    box = np.ones(3)
    f = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", delta_max={1: 0.1}, **VELOCITY_LEVEL))
    res = f.solve(np.zeros(3), P, J, R, obs, -box, box)
    assert res.status == "degraded" and "lex1:cap-infeasible" in res.attempts, res.attempts
    assert res.qdot[0] == pytest.approx(0.4, abs=1e-4)
    assert res.deltas[1] == pytest.approx(0.6, abs=1e-3)


def test_environment_rows_are_never_relaxed_in_lexicographic_mode():
    # A wall row qx <= 0.0 (environment), a hand row qx >= 0.3 (level 1): the hand gives way.
    obs = point_obstacles([[-0.2, 0, 0]], [[0.4, 0, 0]], [1])
    env = EnvironmentRows(C=np.array([[-1.0, 0.0, 0.0]]), lower=np.array([0.0]), h=np.array([0.5]),
                          obstacle_of_row=np.array([0]), actuated=np.array([True]))
    from shared.robot.geometry import GeometryState

    f = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **VELOCITY_LEVEL))
    res = f.solve_geometry(np.array([0.2, 0.0, 0.0]), GeometryState.spheres(P, J, R), obs, -np.ones(3), np.ones(3), env)
    assert res.qdot[0] <= 1e-6
    assert res.deltas[1] == pytest.approx(0.3, abs=1e-3)


def test_mode_is_accepted_by_the_one_config_builder():
    cfg = filter_config({"mode": "lexicographic", "acceleration_aware": {0: True, 1: True}})
    assert cfg.mode == "lexicographic" and cfg.acceleration_aware == {0: True, 1: True}
    with pytest.raises(ValueError, match="mode"):
        filter_config({"mode": "lexicographical"})
    with pytest.raises(ValueError, match="acceleration_aware"):
        filter_config({"acceleration_aware": {0: 1.5}})


# -- the strict stage's deferred solve (FilterConfig.lexicographic_defer) ------------------------
# The deferral spares ProxSuite solves: these tests switch off the dual active-set method, which
# otherwise answers (or proves infeasible) the strict stage before any deferral.
NO_DUAL = {**VELOCITY_LEVEL, "dual_active_set": False}

def _triangle():
    """Two heads (level 0) demanding qx >= 0.3 and qy >= 0.3, a hand (level 1) demanding
    qx + qy <= 0.2: every pair of rows holds together in the box, all three do not."""
    u = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    away = 0.2 / np.sqrt(2.0) - 0.1  # the hand's row: u . q <= 0.1 + away = 0.2 / sqrt(2)
    return point_obstacles([[-0.2, 0, 0], [0, -0.2, 0], 0.2 * u], [[0.4, 0, 0], [0, 0.4, 0], away * u], [0, 0, 1])


def test_infeasible_strict_stage_is_proven_by_the_first_relaxed_stage():
    # No pair of rows is out of reach, so only a solve can show the strict stage infeasible: the
    # first relaxed stage does (its lower bound, delta_1* = 0.4 / sqrt(2) > 0), and the strict
    # stage's ProxSuite solve never runs.
    box = np.ones(3)
    f = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **NO_DUAL))
    res = f.solve(np.zeros(3), P, J, R, _triangle(), -box, box)
    assert res.attempts == ["primary:deferred", "lex1:solved", "tracking:solved"]
    assert res.stage == "lexicographic" and res.status == "relaxed"
    np.testing.assert_allclose(res.qdot, [0.3, 0.3, 0.0], atol=1e-4)
    assert res.deltas[1] == pytest.approx(0.4 / np.sqrt(2.0), abs=1e-3)
    off = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", lexicographic_defer=False, **NO_DUAL))
    ref = off.solve(np.zeros(3), P, J, R, _triangle(), -box, box)
    assert ref.attempts == ["primary:not-solved", "lex1:solved", "tracking:solved"]
    np.testing.assert_allclose(res.qdot, ref.qdot, atol=1e-9)


def test_feasible_strict_stage_the_guesses_miss_is_still_solved_as_the_primary(monkeypatch):
    # The hand is keepable (qx = -0.2): with every guess failing, the strict stage is deferred,
    # lex1 keeps level 1, and the deferred solve then answers: the primary, as without deferral.
    obs = point_obstacles([[0.2, 0, 0]], [[-0.3, 0, 0]], [1])
    perf, box = np.array([0.5, 0.0, 0.0]), np.ones(3)
    f = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **NO_DUAL))
    f.use_kernels = False  # the NumPy path: its guesses are one method (the kernels run them in answer_qp)
    monkeypatch.setattr(f, "_guessed", lambda *args: None)
    res = f.solve(perf, P, J, R, obs, -box, box)
    assert res.attempts[0] == "primary:deferred" and res.attempts[-1] == "primary:solved", res.attempts
    assert (res.stage, res.status) == ("primary", "ok")
    assert res.qdot[0] == pytest.approx(-0.2, abs=1e-4) and res.deltas[1] <= 1e-6


def test_feasible_strict_stage_without_relaxed_levels_is_solved_when_deferred(monkeypatch):
    obs = point_obstacles([[-0.2, 0, 0]], [[0.5, 0, 0]], [0])  # head only: qx >= 0.4
    box = np.ones(3)
    f = HierarchicalCBFFilter(3, FilterConfig(mode="lexicographic", **NO_DUAL))
    f.use_kernels = False  # the NumPy path: its guesses are one method (the kernels run them in answer_qp)
    monkeypatch.setattr(f, "_guessed", lambda *args: None)
    res = f.solve(np.zeros(3), P, J, R, obs, -box, box)
    assert res.attempts == ["primary:deferred", "primary:solved"]
    assert (res.stage, res.status) == ("primary", "ok") and res.qdot[0] == pytest.approx(0.4, abs=1e-4)


def test_deferring_the_strict_stage_changes_no_answer():
    # Over random arm states: the same stage, status and point with and without the deferral; it
    # happens, and some deferred strict stages are never solved (proven infeasible on the way).
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    on = SafetyStep(model, FilterConfig(mode="lexicographic", dual_active_set=False))
    off = SafetyStep(model, FilterConfig(mode="lexicographic", lexicographic_defer=False, dual_active_set=False))
    rng = np.random.default_rng(7)
    deferred = spared = 0
    for _ in range(600):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        a, b = on(q, qdot_perf, obstacles, kin=kin), off(q, qdot_perf, obstacles, kin=kin)
        assert (a.stage, a.status) == (b.stage, b.status), (a.attempts, b.attempts)
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-6)
        if "primary:deferred" in a.attempts:
            deferred += 1
            spared += a.attempts.count("primary:not-solved") < b.attempts.count("primary:not-solved")
        else:
            assert a.attempts == b.attempts
    assert deferred >= 3 and spared >= 2, (deferred, spared)
