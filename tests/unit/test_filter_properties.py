"""Property tests of the hierarchical CBF filter on the FR3 (hypothesis, derandomized).

* the joint box always holds and the output is always finite, whatever the status;
* the strict level (priority 0 rows + box) holds whenever it is feasible (decided independently
  with ``scipy.optimize.linprog``);
* Proposition 1: if the all-strict problem (14) is feasible, the relaxed problem (15) is too;
* Proposition 2: as beta grows the used relaxation goes to 0 and qdot^beta goes to the solution
  qdot* of (14), with the value bound V(beta) <= ||qdot* - qdot_perf||^2 of the paper's proof.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from services.safety.barrier import SphereObstacles
from services.safety.filter import STATUSES, FilterConfig
from services.safety.step import SafetyStep
from shared.robot.model import RobotModel

optimize = pytest.importorskip("scipy.optimize")

TOL = 1e-5
MARGIN = 1e-4
SETTINGS = dict(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

MODEL = RobotModel()
N = MODEL.n
# One filter per configuration for the whole module: QP objects are reused across examples
# exactly as across control cycles (the answer must not depend on that history).
STEPS = {
    "hcbf": SafetyStep(MODEL),
    "cbf": SafetyStep(MODEL, FilterConfig(mode="cbf")),
    "hcbf_capped": SafetyStep(MODEL, FilterConfig(delta_max={1: 0.05, 2: 0.2})),
    "hcbf_warm": SafetyStep(MODEL, FilterConfig(warm_start=True)),
    "lexicographic": SafetyStep(MODEL, FilterConfig(mode="lexicographic")),
    "lexicographic_capped": SafetyStep(MODEL, FilterConfig(mode="lexicographic", delta_max={1: 0.05, 2: 0.2})),
}


# ---------------------------------------------------------------------------------------------
# strategies
# ---------------------------------------------------------------------------------------------

unit = st.floats(0.0, 1.0, allow_nan=False)
sym = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def scenarios(draw, max_obstacles=4, max_speed=0.5):
    """A random configuration, 1..max_obstacles body spheres near random robot spheres, a command."""
    qfrac = np.array(draw(st.lists(unit, min_size=N, max_size=N)))
    q = MODEL.q_min + qfrac * (MODEL.q_max - MODEL.q_min)
    kin = MODEL.compute(q)
    k = draw(st.integers(1, max_obstacles))
    pos, vel, radii, prio = [], [], [], []
    for _ in range(k):
        j = draw(st.integers(0, len(kin.sphere_radii) - 1))
        offset = 0.5 * np.array(draw(st.lists(sym, min_size=3, max_size=3)))
        direction = np.array(draw(st.lists(sym, min_size=3, max_size=3)))
        norm = np.linalg.norm(direction)
        speed = max_speed * draw(unit)
        pos.append(kin.sphere_positions[j] + offset)
        vel.append(direction / norm * speed if norm > 1e-6 else np.zeros(3))
        radii.append(draw(st.floats(0.02, 0.15)))
        prio.append(draw(st.integers(0, 2)))
    obs = SphereObstacles(np.array(pos), np.array(vel), np.array(radii), np.array(prio))
    scale = draw(unit)
    qdot_perf = 1.5 * scale * MODEL.v_max * np.array(draw(st.lists(sym, min_size=N, max_size=N)))
    return q, kin, obs, qdot_perf


def rows_and_box(kin, obs, cfg=FilterConfig()):
    """The rows the filter solves (robot at rest: ``dq`` not given) and the joint box."""
    rows, level = STEPS["hcbf"].cycle_rows(kin.geometry, obs) if cfg == FilterConfig() else \
        SafetyStep(MODEL, cfg).cycle_rows(kin.geometry, obs)
    lo, hi = MODEL.velocity_bounds(kin.q)
    return rows, level, lo, hi


def feasibility_margin(C, lower, lo, hi) -> float:
    """max s s.t. C qdot >= lower + s, lo <= qdot <= hi (s capped at 1); -inf if LP fails."""
    if C.shape[0] == 0:
        return 1.0
    n = C.shape[1]
    res = optimize.linprog(
        np.r_[np.zeros(n), -1.0],
        A_ub=np.hstack([-C, np.ones((C.shape[0], 1))]),
        b_ub=-lower,
        bounds=list(zip(lo, hi)) + [(None, 1.0)],
        method="highs",
    )
    return -res.fun if res.status == 0 else -np.inf


# ---------------------------------------------------------------------------------------------
# always: box and finiteness
# ---------------------------------------------------------------------------------------------


@settings(max_examples=150, **SETTINGS)
@given(scenarios(max_obstacles=4, max_speed=1.0))
def test_box_always_holds_and_output_finite(scenario):
    q, kin, obs, qdot_perf = scenario
    lo, hi = MODEL.velocity_bounds(q)
    for name, step in STEPS.items():
        res = step(q, qdot_perf, obs, kin=kin)
        event(f"{name}: {res.status}")
        assert res.status in STATUSES, name
        assert res.qdot.shape == (N,)
        assert np.all(np.isfinite(res.qdot)), (name, res.qdot)
        assert np.all(res.qdot >= lo) and np.all(res.qdot <= hi), (name, res.qdot, lo, hi)
        assert np.all(np.isfinite(res.h))
        assert all(np.isfinite(v) and v >= 0 for v in res.deltas.values())
        assert res.attempts, name
        if res.status == "ok":
            rows, _, _, _ = rows_and_box(kin, obs, step.config)
            assert np.all(rows.C @ res.qdot >= rows.lower - TOL), name


# ---------------------------------------------------------------------------------------------
# the strict level holds whenever it is feasible
# ---------------------------------------------------------------------------------------------


@settings(max_examples=150, **SETTINGS)
@given(scenarios(max_obstacles=4, max_speed=0.5))
def test_strict_level_holds_whenever_feasible(scenario):
    q, kin, obs, qdot_perf = scenario
    rows, level, lo, hi = rows_and_box(kin, obs)
    strict = level == 0
    margin = feasibility_margin(rows.C[strict], rows.lower[strict], lo, hi)
    res = STEPS["hcbf"](q, qdot_perf, obs, kin=kin)
    event(f"strict feasible={margin >= MARGIN}, stage={res.stage}, status={res.status}")
    if margin >= MARGIN:
        assert res.status in ("ok", "relaxed"), (margin, res.attempts)
        assert res.stage in ("fast", "primary")
        slack = rows.C[strict] @ res.qdot - rows.lower[strict]
        assert slack.size == 0 or slack.min() >= -TOL, (margin, slack.min())
        assert res.deltas.get(0, 0.0) <= TOL
    elif margin < -MARGIN:
        # Strict level infeasible: never claimed ok/relaxed.
        assert res.status in ("degraded", "infeasible"), (margin, res.attempts)


# ---------------------------------------------------------------------------------------------
# Proposition 1: (14) feasible => (15) feasible
# ---------------------------------------------------------------------------------------------


@settings(max_examples=150, **SETTINGS)
@given(scenarios(max_obstacles=4, max_speed=0.5))
def test_proposition1_feasibility_preservation(scenario):
    q, kin, obs, qdot_perf = scenario
    rows, level, lo, hi = rows_and_box(kin, obs)
    margin = feasibility_margin(rows.C, rows.lower, lo, hi)
    cbf = STEPS["cbf"](q, qdot_perf, obs, kin=kin)
    hcbf = STEPS["hcbf"](q, qdot_perf, obs, kin=kin)
    event(f"(14) feasible={margin >= MARGIN}, cbf={cbf.stage}/{cbf.status}, hcbf={hcbf.status}")
    if margin >= MARGIN:
        # The plain CBF problem (14) is feasible and solved ...
        assert cbf.status == "ok", (margin, cbf.attempts)
        assert np.all(rows.C @ cbf.qdot >= rows.lower - TOL)
        # ... so the relaxed problem (15) is feasible too.
        assert hcbf.status in ("ok", "relaxed"), (margin, hcbf.attempts)
        # (15) never costs more than (14): (qdot*, 0) is feasible for it.
        w = FilterConfig().performance_weight
        cost_hcbf = w * np.sum((hcbf.qdot - qdot_perf) ** 2)
        cost_cbf = w * np.sum((cbf.qdot - qdot_perf) ** 2)
        assert cost_hcbf <= cost_cbf + 1e-4 * (1 + cost_cbf)
    elif margin < -MARGIN:
        assert cbf.status == "infeasible", (margin, cbf.attempts)


# ---------------------------------------------------------------------------------------------
# Proposition 2: beta -> inf gives delta -> 0 and qdot^beta -> qdot*
# ---------------------------------------------------------------------------------------------

BETAS = (1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8)


@st.composite
def hand_rush(draw):
    """A hand (priority 1 or 2) rushing at the last link while qdot_perf pushes into it, plus
    optionally a static head elsewhere."""
    qfrac = np.array(draw(st.lists(st.floats(0.1, 0.9), min_size=N, max_size=N)))
    q = MODEL.q_min + qfrac * (MODEL.q_max - MODEL.q_min)
    kin = MODEL.compute(q)
    d = np.array(draw(st.lists(sym, min_size=3, max_size=3)))
    assume(np.linalg.norm(d) > 0.2)
    d /= np.linalg.norm(d)
    ee = kin.sphere_positions[-1]
    pos = [ee + d * draw(st.floats(0.2, 0.35))]
    vel = [-d * draw(st.floats(0.1, 0.5))]
    radii = [draw(st.floats(0.03, 0.1))]
    prio = [draw(st.integers(1, 2))]
    if draw(st.booleans()):
        e = np.array(draw(st.lists(sym, min_size=3, max_size=3)))
        assume(np.linalg.norm(e) > 0.2)
        pos.append(ee + e / np.linalg.norm(e) * draw(st.floats(0.3, 0.5)))
        vel.append(np.zeros(3))
        radii.append(0.1)
        prio.append(0)
    obs = SphereObstacles(np.array(pos), np.array(vel), np.array(radii), np.array(prio))
    J = kin.sphere_jacobians[-1]
    # Away from singularities (there the hand row is nearly unreachable and delta^beta decays
    # too slowly for the fixed beta range) and with a command the robot can follow.
    assume(np.linalg.svd(J, compute_uv=False)[-1] > 0.1)
    qdot_perf = np.linalg.pinv(J) @ (d * draw(st.floats(0.2, 0.6)))
    assume(np.linalg.norm(qdot_perf) < 3.0)
    return q, kin, obs, qdot_perf


@settings(max_examples=80, **SETTINGS)
@given(hand_rush())
def test_proposition2_convergence_to_original_solution(scenario):
    q, kin, obs, qdot_perf = scenario
    w = FilterConfig().performance_weight
    star = STEPS["cbf"](q, qdot_perf, obs, kin=kin)
    assume(star.status == "ok")  # (14) feasible
    # A moderate conflict: beta up to 1e8 then reaches the asymptotic regime (delta ~ 1/beta).
    assume(np.linalg.norm(star.qdot - qdot_perf) < 1.0)
    relaxed_level = int(obs.priorities[0])
    deltas, dists, perf_costs = [], [], []
    for beta in BETAS:
        step = SafetyStep(MODEL, FilterConfig(beta={1: beta, 2: beta}))
        res = step(q, qdot_perf, obs, kin=kin)
        assert res.status in ("ok", "relaxed"), (beta, res.attempts)  # Proposition 1
        delta = res.deltas[relaxed_level]
        deltas.append(delta)
        dists.append(np.linalg.norm(res.qdot - star.qdot))
        perf_costs.append(np.sum((res.qdot - qdot_perf) ** 2))
        # Value bound of the proof: V(beta) <= ||qdot* - qdot_perf||^2 (as w-weighted costs).
        star_cost = w * np.sum((star.qdot - qdot_perf) ** 2)
        assert w * perf_costs[-1] + beta * delta**2 <= star_cost * (1 + 1e-4) + 1e-6, beta
        # Head (if any) strict throughout.
        assert res.deltas.get(0, 0.0) <= TOL
    assume(deltas[0] > 1e-3)  # relaxation is actually used at small beta
    event(f"head present={len(obs) > 1}")
    deltas, dists, perf_costs = map(np.array, (deltas, dists, perf_costs))
    # delta^beta non-increasing and -> 0
    assert np.all(np.diff(deltas) <= 1e-6 + 1e-3 * deltas[:-1]), deltas
    assert deltas[-1] < 1e-3, deltas
    # ||qdot^beta - qdot_perf|| non-decreasing (penalty methods trade performance for delta)
    assert np.all(np.diff(perf_costs) >= -1e-6 - 1e-3 * perf_costs[:-1]), perf_costs
    # qdot^beta -> qdot*. The distance itself need not be monotone while beta is small (a
    # few-% rise between 1e1 and 1e3 occurs); once the penalty dominates (beta >= 1e4 here) it
    # decreases, asymptotically like 1/beta, as delta does.
    tail = slice(BETAS.index(1e4), None)
    assert np.all(np.diff(dists[tail]) <= 1e-6 + 1e-3 * dists[tail][:-1]), dists
    assert dists[-1] < 1e-3 * max(1.0, dists[0]) and dists[-1] < 0.05 * dists[0], dists
    if deltas[-2] > 1e-6:
        assert deltas[-1] <= 0.2 * deltas[-2], deltas  # ~1/beta decay


def test_solution_independent_of_performance_weight():
    q = np.array([-2.0250982605022503, -0.7809885027267337, 1.5670490033245525, -1.4087742888017785,
                  -2.0346331164488793, 2.305177293253484, -0.11378915875861795])
    qdot_perf = np.array([-3.8565218783807892e-01, 1.7888827158566820e-01, -2.2094178860565861e-01,
                          7.6116573131977361e-01, 3.6897953883417357e-02, -2.1702837410758896e-01, 0.0])
    obs = SphereObstacles(
        np.array([[0.6253458490665589, -0.0009480444008643507, 0.9038908966152046]]),
        np.array([[0.020668422998307297, 0.07710260217118597, -0.29612579464240135]]),
        np.array([0.06014396142899245]),
        np.array([1]),
    )
    ref = SafetyStep(MODEL, FilterConfig(mode="cbf"))(q, qdot_perf, obs)  # weight 200
    unit_w = SafetyStep(MODEL, FilterConfig(mode="cbf", performance_weight=1.0))(q, qdot_perf, obs)
    assert ref.status == unit_w.status == "ok"
    np.testing.assert_allclose(unit_w.qdot, ref.qdot, atol=1e-4)
    # Proposition 2 with the paper's unit performance weight
    hc = SafetyStep(MODEL, FilterConfig(performance_weight=1.0, beta={1: 1e6}))(q, qdot_perf, obs)
    assert np.linalg.norm(hc.qdot - ref.qdot) < 1e-3


# ---------------------------------------------------------------------------------------------
# the answer does not depend on the filter's history (QP objects are reused, not warm-started)
# ---------------------------------------------------------------------------------------------


@settings(max_examples=60, **SETTINGS)
@given(scenarios(max_obstacles=3, max_speed=0.5))
def test_answer_independent_of_history(scenario):
    q, kin, obs, qdot_perf = scenario
    shared = STEPS["hcbf"](q, qdot_perf, obs, kin=kin)
    fresh = SafetyStep(MODEL)(q, qdot_perf, obs, kin=kin)
    assert shared.status == fresh.status
    assert shared.attempts == fresh.attempts
    np.testing.assert_allclose(shared.qdot, fresh.qdot, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# the same guarantees with the services' geometry (capsules) and a static table
# ---------------------------------------------------------------------------------------------

from services.safety.environment import Environment  # noqa: E402

HAND = RobotModel(geometry="fr3_hand")
TABLE = Environment.from_config([{"type": "plane", "name": "table", "normal": [0, 0, 1], "point": [0, 0, -0.3]}])
HAND_STEP = SafetyStep(HAND, environment=TABLE)


@st.composite
def hand_scenarios(draw, max_obstacles=3, max_speed=0.5):
    qfrac = np.array(draw(st.lists(st.floats(0.05, 0.95), min_size=N, max_size=N)))
    q = HAND.q_min + qfrac * (HAND.q_max - HAND.q_min)
    kin = HAND.compute(q)
    g = kin.geometry
    k = draw(st.integers(1, max_obstacles))
    pos, vel, radii, prio = [], [], [], []
    for _ in range(k):
        j = draw(st.integers(2, len(g) - 1))  # near a moving link
        s = draw(unit)
        offset = 0.4 * np.array(draw(st.lists(sym, min_size=3, max_size=3)))
        direction = np.array(draw(st.lists(sym, min_size=3, max_size=3)))
        norm = np.linalg.norm(direction)
        pos.append(g.a[j] + s * (g.b[j] - g.a[j]) + offset)
        vel.append(direction / norm * max_speed * draw(unit) if norm > 1e-6 else np.zeros(3))
        radii.append(draw(st.floats(0.02, 0.12)))
        prio.append(draw(st.integers(0, 2)))
    obs = SphereObstacles(np.array(pos), np.array(vel), np.array(radii), np.array(prio))
    qdot_perf = 1.5 * draw(unit) * HAND.v_max * np.array(draw(st.lists(sym, min_size=N, max_size=N)))
    return q, kin, obs, qdot_perf


@settings(max_examples=120, **SETTINGS)
@given(hand_scenarios())
def test_capsules_and_table_strict_level_holds_whenever_feasible(scenario):
    """Level 0 and the table (never relaxed) hold whenever an LP finds them feasible; the box
    and finiteness always hold; unactuated rows never make a feasible cycle infeasible."""
    q, kin, obs, qdot_perf = scenario
    cfg = HAND_STEP.config
    rows, level = HAND_STEP.cycle_rows(kin.geometry, obs)  # what the filter solves (braking on level 0)
    env = TABLE.rows(kin.geometry, cfg.environment_gamma, cfg.epsilon)
    strict = (level == 0) & rows.actuated
    C = np.vstack([rows.C[strict], env.C[env.actuated]])
    lower = np.concatenate([rows.lower[strict], env.lower[env.actuated]])
    lo, hi = HAND.velocity_bounds(q)
    margin = feasibility_margin(C, lower, lo, hi)
    res = HAND_STEP(q, qdot_perf, obs, kin=kin)
    event(f"strict+table feasible={margin >= MARGIN}, stage={res.stage}")
    assert np.all(np.isfinite(res.qdot)) and np.all(res.qdot >= lo) and np.all(res.qdot <= hi)
    if margin >= MARGIN:
        assert res.stage in ("fast", "primary"), (margin, res.attempts)
        slack = C @ res.qdot - lower
        assert slack.size == 0 or slack.min() >= -TOL, (margin, slack.min())
    elif margin < -MARGIN:
        assert res.status in ("degraded", "infeasible"), (margin, res.attempts)
