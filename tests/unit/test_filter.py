"""Unit tests of the hierarchical CBF safety filter (paper Eq. 14-15, Fig. 11, fallback chain).

Most cases use the FR3 model at its mid-range pose (the arm lies in the x-z plane, so the
y direction is a free lateral direction for the last link sphere) with obstacles placed
relative to the link-7 sphere; the exact feasibility situations of the fallback chain use a
synthetic point robot (identity Jacobian), which makes every row ``qdot_x >= b`` by hand.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.safety.barrier import FilterInputError, SphereObstacles, barrier_rows
from services.safety.filter import STATUSES, FilterConfig, FilterResult, HierarchicalCBFFilter
from services.safety.step import SafetyStep
from shared.robot.model import RobotModel
from shared.robot.geometry import GeometryState

TOL = 1e-5  # accepted violation of a strict row (FilterConfig.check_tolerance)
Y = np.array([0.0, 1.0, 0.0])
X = np.array([1.0, 0.0, 0.0])
Z = np.array([0.0, 0.0, 1.0])


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fr3() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="module")
def pose(fr3):
    q = fr3.q_mid.copy()
    kin = fr3.compute(q)
    lo, hi = fr3.velocity_bounds(q)
    return q, kin, lo, hi


def obstacles(pos, vel=None, radii=None, prio=None) -> SphereObstacles:
    pos = np.atleast_2d(np.asarray(pos, dtype=float))
    k = pos.shape[0]
    vel = np.zeros((k, 3)) if vel is None else np.atleast_2d(np.asarray(vel, dtype=float))
    radii = np.full(k, 0.1) if radii is None else np.asarray(radii, dtype=float)
    prio = np.zeros(k, dtype=int) if prio is None else np.asarray(prio)
    return SphereObstacles(pos, vel, radii, prio)


def rows_of(kin, obs: SphereObstacles, cfg: FilterConfig, dq=None):
    """The rows the filter solves (Eq. 11-13, acceleration-aware where ``cfg`` says so)."""
    geometry = GeometryState.spheres(kin.sphere_positions, kin.sphere_jacobians, kin.sphere_radii)
    return HierarchicalCBFFilter(kin.sphere_jacobians.shape[2], cfg).cycle_rows(geometry, obs, dq)[0]


def test_rows_of_without_braking_are_the_papers_rows(fr3, pose):
    q, kin, lo, hi = pose
    obs = obstacles([kin.sphere_positions[-1] + 0.25 * Y], vel=[-0.2 * Y], prio=[0])
    cfg = FilterConfig(acceleration_aware={})
    gamma = np.array([cfg.gamma_of(lv) for lv in obs.priorities])
    paper = barrier_rows(kin.sphere_positions, kin.sphere_jacobians, kin.sphere_radii, obs, gamma, cfg.epsilon)
    ours = rows_of(kin, obs, cfg)
    # equal up to rounding: the filter's rows come from the compiled kernel (services.safety.kernels)
    np.testing.assert_allclose(ours.C, paper.C, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ours.lower, paper.lower, rtol=0, atol=1e-12)


def slack_per_obstacle(kin, obs, cfg, qdot) -> np.ndarray:
    """min over robot spheres of ``C qdot - lower`` for each obstacle (>= 0: rows hold)."""
    rows = rows_of(kin, obs, cfg)
    return (rows.C @ qdot - rows.lower).reshape(len(obs), -1).min(axis=1)


def assert_in_box(qdot, lo, hi):
    assert qdot.shape == lo.shape
    assert np.all(np.isfinite(qdot))
    assert np.all(qdot >= lo) and np.all(qdot <= hi), (qdot, lo, hi)


def ee_velocity_command(kin, v) -> np.ndarray:
    """Joint velocity moving the link-7 sphere with Cartesian velocity ``v``."""
    return np.linalg.pinv(kin.sphere_jacobians[-1]) @ np.asarray(v, dtype=float)


class PointRobot:
    """One sphere at the origin, J = I (n = 3): row for an obstacle is ``A qdot >= -g h + A pdot``
    (the velocity-level rows: tests that compute them by hand set ``acceleration_aware={}``)."""

    n = 3

    def __init__(self, radius=0.05, box=1.0):
        self.P = np.zeros((1, 3))
        self.J = np.eye(3)[None]
        self.R = np.array([radius])
        self.lo = np.full(3, -box)
        self.hi = np.full(3, box)

    def solve(self, filt: HierarchicalCBFFilter, qdot_perf, obs, lo=None, hi=None) -> FilterResult:
        return filt.solve(
            np.asarray(qdot_perf, dtype=float), self.P, self.J, self.R, obs,
            self.lo if lo is None else lo, self.hi if hi is None else hi,
        )

    def slack(self, obs, qdot, gamma=1.0):
        rows = barrier_rows(self.P, self.J, self.R, obs, np.full(len(obs), gamma))
        return rows.C @ qdot - rows.lower


def reference_qp(C, lower, lo, hi, qdot_perf, relaxed_groups=None, betas=None, w=200.0):
    """Independent minimiser (SciPy SLSQP) of w||q - q_perf||^2 + sum beta delta^2."""
    optimize = pytest.importorskip("scipy.optimize")
    n = C.shape[1]
    groups = np.full(C.shape[0], -1) if relaxed_groups is None else relaxed_groups
    g = 0 if betas is None else len(betas)
    D = np.zeros((C.shape[0], g))
    for r, grp in enumerate(groups):
        if grp >= 0:
            D[r, grp] = 1.0
    A = np.hstack([C, D])
    wv = np.r_[np.full(n, w), np.asarray(betas if betas is not None else [], dtype=float)]
    target = np.r_[qdot_perf, np.zeros(g)]
    x0 = np.r_[np.clip(qdot_perf, lo, hi), np.full(g, 10.0)]
    res = optimize.minimize(
        lambda x: np.sum(wv * (x - target) ** 2) / w,
        x0,
        jac=lambda x: 2 * wv * (x - target) / w,
        bounds=list(zip(lo, hi)) + [(0, None)] * g,
        constraints=[{"type": "ineq", "fun": lambda x: A @ x - lower, "jac": lambda x: A}],
        method="SLSQP",
        options=dict(ftol=1e-14, maxiter=1000),
    )
    assert res.success, res.message
    return res.x[:n], res.x[n:]


# ---------------------------------------------------------------------------------------------
# fast path
# ---------------------------------------------------------------------------------------------


def test_no_obstacle_returns_clipped_performance_command(fr3, pose):
    q, kin, lo, hi = pose
    step = SafetyStep(fr3)
    qdot_perf = np.array([3.0, -0.5, 0.2, -4.0, 1.0, 0.0, 9.0])  # some entries outside the box
    res = step(q, qdot_perf, SphereObstacles.empty())
    np.testing.assert_array_equal(res.qdot, np.clip(qdot_perf, lo, hi))
    assert res.stage == "fast" and res.status == "ok"
    assert res.attempts == ["fast"]
    assert res.iterations == 0 and res.deltas == {}
    assert res.h.shape == (0, len(kin.sphere_radii))
    assert step.filter._qps == {}  # no QP was needed


def test_far_obstacle_takes_fast_path(fr3, pose):
    q, kin, lo, hi = pose
    qdot_perf = np.full(7, 0.3)
    obs = obstacles([[3.0, 3.0, 3.0]], vel=[[0.1, 0.0, 0.0]], prio=[1])
    res = SafetyStep(fr3)(q, qdot_perf, obs)
    np.testing.assert_array_equal(res.qdot, np.clip(qdot_perf, lo, hi))
    assert (res.stage, res.status) == ("fast", "ok")
    assert res.deltas == {1: 0.0}
    assert np.all(res.h > 3.0)
    np.testing.assert_allclose(res.min_h_per_obstacle(), res.h.min(axis=1))


def test_robot_without_spheres_takes_fast_path():
    filt = HierarchicalCBFFilter(2)
    res = filt.solve(np.array([5.0, -5.0]), np.zeros((0, 3)), np.zeros((0, 3, 2)), np.zeros(0),
                     obstacles([[0.0, 0.0, 0.0]]), -np.ones(2), np.ones(2))
    np.testing.assert_array_equal(res.qdot, [1.0, -1.0])
    assert (res.stage, res.status) == ("fast", "ok")


# ---------------------------------------------------------------------------------------------
# primary stage on the FR3
# ---------------------------------------------------------------------------------------------


def test_obstacle_in_the_way_changes_the_command_and_strict_rows_hold(fr3, pose):
    q, kin, lo, hi = pose
    cfg = FilterConfig()
    ee = kin.sphere_positions[-1]
    qdot_perf = ee_velocity_command(kin, 0.5 * Y)  # drive the last link into the head
    obs = obstacles([ee + 0.25 * Y], vel=[-0.2 * Y], prio=[0])
    rows = rows_of(kin, obs, cfg)
    assert np.any(rows.C @ np.clip(qdot_perf, lo, hi) < rows.lower), "scenario must be active"

    res = SafetyStep(fr3, cfg)(q, qdot_perf, obs)
    assert res.stage == "primary" and res.status == "ok", res.attempts
    assert res.attempts == ["primary:solved"]
    assert np.linalg.norm(res.qdot - qdot_perf) > 0.1
    assert np.all(rows.C @ res.qdot >= rows.lower - TOL)
    assert_in_box(res.qdot, lo, hi)
    assert res.deltas[0] <= TOL
    # The last link now moves away from (or at least not into) the head faster than the CBF bound.
    assert (kin.sphere_jacobians[-1] @ res.qdot)[1] < 0.5
    # It is the minimiser of Eq. 14 (checked against an independent solver).
    ref, _ = reference_qp(rows.C, rows.lower, lo, hi, qdot_perf)
    np.testing.assert_allclose(res.qdot, ref, atol=1e-4)
    # A QP whose guessed active set passes the KKT test needs no ProxSuite iteration.
    assert res.solve_us > 0 and res.qp_us >= 0 and res.iterations >= 0


def test_hcbf_head_strict_hand_relaxed_under_conflict(fr3, pose):
    q, kin, lo, hi = pose
    cfg = FilterConfig()  # beta_1 = 500
    ee = kin.sphere_positions[-1]
    # Head rushes in from -y (robot must go +y), hand from +y (robot must go -y).
    obs = obstacles([ee - 0.25 * Y, ee + 0.25 * Y], vel=[0.5 * Y, -0.5 * Y], prio=[0, 1])
    res = SafetyStep(fr3, cfg)(q, np.zeros(7), obs)
    assert res.stage == "primary" and res.status == "relaxed", res.attempts
    head, hand = slack_per_obstacle(kin, obs, cfg, res.qdot)
    assert head >= -TOL
    assert hand < -1e-2
    assert res.deltas[0] <= TOL
    assert res.deltas[1] > 1e-2
    assert res.deltas[1] == pytest.approx(-hand, abs=1e-9)
    assert_in_box(res.qdot, lo, hi)
    # Optimal for Eq. 15 (qdot, delta) against an independent solver.
    rows = rows_of(kin, obs, cfg)
    groups = np.where(rows.obstacle_of_row == 1, 0, -1)
    ref, ref_delta = reference_qp(rows.C, rows.lower, lo, hi, np.zeros(7), groups, [cfg.beta_of(1)])
    np.testing.assert_allclose(res.qdot, ref, atol=1e-4)
    assert res.deltas[1] == pytest.approx(ref_delta[0], abs=1e-4)

    # The plain CBF cannot satisfy both: it ends in its priority-blind last resort.
    cbf = SafetyStep(fr3, FilterConfig(mode="cbf"))(q, np.zeros(7), obs)
    assert cbf.status == "infeasible" and cbf.stage == "last_resort", cbf.attempts
    assert_in_box(cbf.qdot, lo, hi)
    # ... and there, unlike hcbf, the head is violated as well.
    assert slack_per_obstacle(kin, obs, cfg, cbf.qdot)[0] < -1e-2


def test_smaller_beta_relaxes_more(fr3, pose):
    q, kin, lo, hi = pose
    ee = kin.sphere_positions[-1]
    obs = obstacles([ee - 0.25 * Y, ee + 0.25 * Y], vel=[0.5 * Y, -0.5 * Y], prio=[0, 1])
    used = [SafetyStep(fr3, FilterConfig(beta={1: b}))(q, np.zeros(7), obs).deltas[1] for b in (50.0, 500.0, 5000.0)]
    assert used[0] > used[1] > used[2] > 0


def test_cbf_mode_all_rows_strict_when_feasible(fr3, pose):
    q, kin, lo, hi = pose
    cfg = FilterConfig(mode="cbf", gamma={1: 2.0})
    ee = kin.sphere_positions[-1]
    qdot_perf = ee_velocity_command(kin, 0.5 * Y)
    obs = obstacles([ee + 0.25 * Y, ee - 0.3 * Y], vel=[-0.2 * Y, 0.05 * Y], prio=[1, 0])
    res = SafetyStep(fr3, cfg)(q, qdot_perf, obs)
    assert res.stage == "primary" and res.status == "ok", res.attempts
    rows = rows_of(kin, obs, cfg)  # uses gamma 2 for the hand
    assert np.all(rows.C @ res.qdot >= rows.lower - TOL)
    assert all(d <= TOL for d in res.deltas.values())
    assert_in_box(res.qdot, lo, hi)
    # hcbf with a weak hand weight relaxes the hand instead on the same problem.
    hc = SafetyStep(fr3, FilterConfig(beta={1: 10.0}, gamma={1: 2.0}))(q, qdot_perf, obs)
    assert hc.status == "relaxed" and hc.deltas[1] > 1e-3
    assert np.linalg.norm(hc.qdot - qdot_perf) < np.linalg.norm(res.qdot - qdot_perf)


def test_epsilon_and_per_level_gamma_enter_the_rows(fr3, pose):
    q, kin, lo, hi = pose
    ee = kin.sphere_positions[-1]
    obs = obstacles([ee + 0.3 * Y], prio=[2])
    res = SafetyStep(fr3, FilterConfig(epsilon=0.02))(q, np.zeros(7), obs)
    dist = np.linalg.norm(kin.sphere_positions - obs.positions[0], axis=1)
    np.testing.assert_allclose(res.h[0], dist - kin.sphere_radii - 0.1 - 0.02, atol=1e-12)
    # A larger gamma lets the robot approach faster: the admissible approach speed grows.
    qdot_perf = ee_velocity_command(kin, 2.0 * Y)
    speeds = []
    for g in (0.5, 1.0, 4.0):
        r = SafetyStep(fr3, FilterConfig(mode="cbf", gamma={2: g}))(q, qdot_perf, obs)
        assert r.status == "ok"
        speeds.append((kin.sphere_jacobians[-1] @ r.qdot)[1])
    assert speeds[0] < speeds[1] < speeds[2]


# ---------------------------------------------------------------------------------------------
# delta_max (Fig. 11)
# ---------------------------------------------------------------------------------------------


def test_delta_max_caps_the_relaxation(fr3, pose):
    q, kin, lo, hi = pose
    ee = kin.sphere_positions[-1]
    qdot_perf = ee_velocity_command(kin, 0.5 * Y)  # pushes into the hand
    obs = obstacles([ee - 0.25 * Y, ee + 0.25 * Y], vel=[0.0 * Y, -0.2 * Y], prio=[0, 1])
    free = SafetyStep(fr3, FilterConfig(beta={1: 50.0}, epsilon=0.0))(q, qdot_perf, obs)
    assert free.status == "relaxed"
    used = []
    for cap in (0.3, 0.1, 0.02):
        cfg = FilterConfig(beta={1: 50.0}, delta_max={1: cap}, epsilon=0.0)
        res = SafetyStep(fr3, cfg)(q, qdot_perf, obs)
        assert res.stage == "primary" and res.status == "relaxed", res.attempts
        assert res.deltas[1] <= cap + TOL
        assert res.deltas[1] == pytest.approx(cap, abs=1e-4)  # the cap is active here
        head, hand = slack_per_obstacle(kin, obs, cfg, res.qdot)
        assert head >= -TOL and hand >= -cap - TOL
        assert_in_box(res.qdot, lo, hi)
        used.append(res.deltas[1])
        # Fig. 11: the cap limits how fast the hand may be approached.
        assert res.deltas[1] < free.deltas[1] - 0.1
    assert used[0] > used[1] > used[2]


def test_infeasible_cap_falls_back_to_secondary_without_caps(fr3, pose):
    q, kin, lo, hi = pose
    ee = kin.sphere_positions[-1]
    qdot_perf = ee_velocity_command(kin, 0.5 * Y)
    # Both rushing: satisfying the head needs more hand relaxation than the cap allows.
    obs = obstacles([ee - 0.25 * Y, ee + 0.25 * Y], vel=[0.3 * Y, -0.3 * Y], prio=[0, 1])
    cfg = FilterConfig(beta={1: 50.0}, delta_max={1: 0.1})
    res = SafetyStep(fr3, cfg)(q, qdot_perf, obs)
    assert res.status == "degraded" and res.stage == "secondary", res.attempts
    assert res.attempts == ["primary:not-solved", "secondary:solved"]
    assert res.imminent == 0
    head, hand = slack_per_obstacle(kin, obs, cfg, res.qdot)
    assert head >= -TOL
    assert res.deltas[1] > 0.1  # the cap was dropped
    assert_in_box(res.qdot, lo, hi)


# ---------------------------------------------------------------------------------------------
# infeasible problems: bounded time, defined fallback
# ---------------------------------------------------------------------------------------------


def _timed(step, *args, repeats=5):
    step(*args)  # warm-up (creates the QP objects)
    times, results = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        results.append(step(*args))
        times.append(time.perf_counter() - t)
    return results, np.array(times)


@pytest.mark.parametrize(
    "name, offsets, speeds, prios, expected",
    [
        ("one head at 3 m/s", [0.25 * X], [-3.0 * X], [0], {"infeasible"}),
        ("one head at 3 m/s from +y", [0.25 * Y], [-3.0 * Y], [0], {"infeasible"}),
        ("two heads squeezing", [0.22 * Y, -0.22 * Y], [-1.5 * Y, 1.5 * Y], [0, 0], {"degraded", "infeasible"}),
        ("two heads and a hand", [0.22 * Y, -0.22 * Y, 0.2 * Z], [-3 * Y, 3 * Y, -3 * Z], [0, 0, 1],
         {"degraded", "infeasible"}),
    ],
)
def test_infeasible_problem_returns_quickly_with_defined_fallback(fr3, pose, name, offsets, speeds, prios, expected):
    q, kin, lo, hi = pose
    ee = kin.sphere_positions[-1]
    obs = obstacles([ee + o for o in offsets], vel=speeds, prio=prios)
    step = SafetyStep(fr3)
    results, times = _timed(step, q, np.zeros(7), obs)
    print(f"\n[{name}] infeasible-call wall times (ms): " + ", ".join(f"{1e3 * t:.2f}" for t in times)
          + f"; status {results[0].status}, attempts {results[0].attempts}, iterations {results[0].iterations}")
    assert np.all(times < 0.020), times
    for res in results:
        assert res.status in expected, res.attempts
        assert res.status != "ok"
        assert_in_box(res.qdot, lo, hi)
        assert res.attempts[0] == "primary:not-solved"
        assert res.attempts[-1] in (f"{res.stage}:solved", "stop")
        assert res.stage in ("secondary", "last_resort", "stop")
        assert res.solve_us <= 1e6 * times.max() * 1.5 + 1e3
    # Deterministic: the same problem gives the same answer every cycle.
    for res in results[1:]:
        np.testing.assert_allclose(res.qdot, results[0].qdot, atol=1e-9)
        assert res.attempts == results[0].attempts


def test_single_head_infeasible_skips_secondary():
    """One level-0 obstacle and no caps: the secondary problem equals the primary one."""
    robot = PointRobot()
    obs = obstacles([[0.2, 0.0, 0.0]], vel=[[-3.0, 0.0, 0.0]], radii=[0.05])  # needs qx <= -2.9
    res = robot.solve(HierarchicalCBFFilter(3), np.zeros(3), obs)
    assert res.attempts == ["primary:not-solved", "last_resort:solved"]
    assert res.status == "infeasible" and res.stage == "last_resort"
    assert res.imminent == -1
    assert_in_box(res.qdot, robot.lo, robot.hi)
    # Best effort: as far from the head as the box allows.
    assert res.qdot[0] == pytest.approx(-1.0, abs=1e-6)


def test_last_resort_protects_the_head_better_than_plain_cbf():
    """Infeasible head + hand: hcbf's last resort is priority-aware, cbf's is priority-blind."""
    robot = PointRobot()
    # head (+x, needs qx <= -1.5: beyond the box) and hand (-x, needs qx >= 0.5)
    obs = obstacles(
        [[0.2, 0.0, 0.0], [-0.2, 0.0, 0.0]], vel=[[-1.6, 0.0, 0.0], [0.6, 0.0, 0.0]], radii=[0.05, 0.05], prio=[0, 1]
    )
    hc = robot.solve(HierarchicalCBFFilter(3, FilterConfig(epsilon=0.0, acceleration_aware={})), np.zeros(3), obs)
    cb = robot.solve(HierarchicalCBFFilter(3, FilterConfig(mode="cbf", epsilon=0.0, acceleration_aware={})), np.zeros(3), obs)
    assert hc.status == cb.status == "infeasible"
    assert hc.stage == cb.stage == "last_resort"
    assert hc.qdot[0] == pytest.approx(-1.0, abs=1e-4)  # head first, up to the box
    assert hc.deltas[0] == pytest.approx(0.5, abs=1e-4)
    assert cb.deltas[0] > hc.deltas[0] + 0.3  # the plain CBF splits the violation
    assert cb.deltas[0] == pytest.approx(cb.deltas[1], abs=1e-3)


# ---------------------------------------------------------------------------------------------
# secondary mechanism: the most imminent level-0 obstacle stays strict
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_secondary_keeps_most_imminent_head_strict_point_robot(order):
    robot = PointRobot()
    # A: h = 0.1, closing 1.0 m/s (ttc 0.1 s)  -> row qx <= -0.9
    # B: h = 0.2, closing 0.5 m/s (ttc 0.4 s)  -> row qx >= 0.3
    a = ([0.2, 0.0, 0.0], [-1.0, 0.0, 0.0])
    b = ([-0.3, 0.0, 0.0], [0.5, 0.0, 0.0])
    pair = [a, b] if order == (0, 1) else [b, a]
    obs = obstacles([p for p, _ in pair], vel=[v for _, v in pair], radii=[0.05, 0.05], prio=[0, 0])
    ia = order.index(0)  # index of A
    res = robot.solve(HierarchicalCBFFilter(3, FilterConfig(epsilon=0.0, acceleration_aware={})), np.array([0.5, 0.2, -0.1]), obs)
    assert res.status == "degraded" and res.stage == "secondary", res.attempts
    assert res.attempts == ["primary:not-solved", "secondary:solved"]
    assert res.imminent == ia
    slack = robot.slack(obs, res.qdot)
    assert slack[ia] >= -TOL
    assert slack[1 - ia] < -1.0
    assert res.qdot[0] == pytest.approx(-0.9, abs=1e-4)
    np.testing.assert_allclose(res.qdot[1:], [0.2, -0.1], atol=1e-4)  # untouched directions
    assert_in_box(res.qdot, robot.lo, robot.hi)


def test_secondary_penetrating_obstacle_is_most_imminent():
    robot = PointRobot()
    # A already overlaps (h < 0) but is static: row qx >= 0.05 (push away along +x).
    # B is clear but approaching fast from +x: row qx <= -0.5.
    obs = obstacles([[-0.05, 0.0, 0.0], [0.25, 0.0, 0.0]], vel=[[0, 0, 0], [-0.6, 0, 0]], radii=[0.05, 0.1], prio=[0, 0])
    res = robot.solve(HierarchicalCBFFilter(3, FilterConfig(acceleration_aware={})), np.zeros(3), obs)
    assert res.h[0, 0] < 0 < res.h[1, 0]
    assert res.status == "degraded" and res.imminent == 0, res.attempts
    assert robot.slack(obs, res.qdot)[0] >= -TOL


def test_secondary_keeps_lower_levels_below_the_relaxed_head():
    robot = PointRobot()
    # Heads A (imminent) and B conflict; a hand C (priority 1) agrees with B.
    obs = obstacles(
        [[0.2, 0.0, 0.0], [-0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]],
        vel=[[-1.0, 0, 0], [0.5, 0, 0], [0.5, 0, 0]],
        radii=[0.05, 0.05, 0.05],
        prio=[0, 0, 1],
    )
    res = robot.solve(HierarchicalCBFFilter(3, FilterConfig(acceleration_aware={})), np.zeros(3), obs)
    assert res.status == "degraded" and res.imminent == 0
    assert robot.slack(obs, res.qdot)[0] >= -TOL
    assert res.deltas[0] > 1.0 and res.deltas[1] > 1.0


def test_secondary_keeps_most_imminent_head_strict_fr3(fr3, pose):
    q, kin, lo, hi = pose
    ee = kin.sphere_positions[-1]
    cfg = FilterConfig()
    # Index 1 is close and fast (ttc ~0.06 s), index 0 farther and slower.
    obs = obstacles([ee - 0.35 * Y, ee + 0.22 * Y], vel=[0.3 * Y, -1.0 * Y], prio=[0, 0])
    for i in range(2):  # each one alone is feasible
        alone = SafetyStep(fr3, cfg)(q, np.zeros(7), obstacles([obs.positions[i]], vel=[obs.velocities[i]]))
        assert alone.status == "ok", alone.attempts
    res = SafetyStep(fr3, cfg)(q, np.zeros(7), obs)
    assert res.status == "degraded" and res.stage == "secondary", res.attempts
    assert res.imminent == 1
    s = slack_per_obstacle(kin, obs, cfg, res.qdot)
    assert s[1] >= -TOL and s[0] < -0.1
    assert_in_box(res.qdot, lo, hi)


# ---------------------------------------------------------------------------------------------
# input validation
# ---------------------------------------------------------------------------------------------


def _good_inputs(fr3, pose):
    q, kin, lo, hi = pose
    ee = kin.sphere_positions[-1]
    return dict(
        qdot_perf=np.zeros(7),
        sphere_positions=kin.sphere_positions.copy(),
        sphere_jacobians=kin.sphere_jacobians.copy(),
        sphere_radii=kin.sphere_radii.copy(),
        obstacles=obstacles([ee + 0.25 * Y], vel=[-0.2 * Y]),
        qdot_lo=lo.copy(),
        qdot_hi=hi.copy(),
    )


def _nan_at(a, idx, value=np.nan):
    a = np.array(a, dtype=float, copy=True)
    a[idx] = value
    return a


@pytest.mark.parametrize(
    "key, make, field",
    [
        ("qdot_perf", lambda g: _nan_at(g, 3), "qdot_perf"),
        ("qdot_perf", lambda g: _nan_at(g, 0, np.inf), "qdot_perf"),
        ("qdot_perf", lambda g: _nan_at(g, 6, -np.inf), "qdot_perf"),
        ("qdot_perf", lambda g: np.zeros(6), "qdot_perf"),
        ("qdot_perf", lambda g: np.zeros((7, 1)), "qdot_perf"),
        ("qdot_perf", lambda g: "fast", "qdot_perf"),
        ("sphere_positions", lambda g: g[:, :2], "sphere_positions"),
        ("sphere_positions", lambda g: _nan_at(g, (2, 1)), "sphere_positions"),
        ("sphere_jacobians", lambda g: g[:, :, :6], "sphere_jacobians"),
        ("sphere_jacobians", lambda g: g[:5], "sphere_jacobians"),
        ("sphere_jacobians", lambda g: g[:, :2, :], "sphere_jacobians"),
        ("sphere_jacobians", lambda g: _nan_at(g, (0, 0, 0), np.inf), "sphere_jacobians"),
        ("sphere_radii", lambda g: _nan_at(g, 1, -0.01), "sphere_radii"),
        ("sphere_radii", lambda g: _nan_at(g, 1), "sphere_radii"),
        ("sphere_radii", lambda g: g[:5], "sphere_radii"),
        ("qdot_lo", lambda g: _nan_at(g, 2), "qdot_lo"),
        ("qdot_lo", lambda g: g[:6], "qdot_lo"),
        ("qdot_hi", lambda g: _nan_at(g, 2, np.inf), "qdot_hi"),
        ("qdot_hi", lambda g: np.zeros(8), "qdot_hi"),
        ("qdot_lo", lambda g: _nan_at(g, 4, 6.0), "qdot_lo"),  # lo > hi
        ("obstacles", lambda g: [[0.5, 0.0, 0.5]], "obstacles"),
        ("obstacles", lambda g: None, "obstacles"),
    ],
)
def test_solve_input_validation(fr3, pose, key, make, field):
    inputs = _good_inputs(fr3, pose)
    inputs[key] = make(inputs[key])
    filt = HierarchicalCBFFilter(7)
    with pytest.raises(FilterInputError) as info:
        filt.solve(**inputs)
    assert info.value.field.startswith(field), info.value.field
    assert isinstance(info.value, ValueError)


def test_solve_accepts_lists_and_equal_bounds(fr3, pose):
    inputs = _good_inputs(fr3, pose)
    inputs["qdot_perf"] = [0.1] * 7
    inputs["qdot_lo"] = inputs["qdot_hi"] = np.zeros(7)
    res = HierarchicalCBFFilter(7).solve(**inputs)
    np.testing.assert_array_equal(res.qdot, np.zeros(7))
    assert res.status in STATUSES


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(mode="qp"),
        dict(gamma={0: 0.0}),
        dict(gamma={1: -1.0}),
        dict(gamma={1: float("nan")}),
        dict(gamma={1: float("inf")}),
        dict(gamma={-1: 1.0}),
        dict(gamma={"1": 1.0}),
        dict(gamma={1.5: 1.0}),
        dict(beta={0: 100.0}),
        dict(beta={1: 0.0}),
        dict(beta={2: -5.0}),
        dict(beta={1: float("nan")}),
        dict(beta={1: float("inf")}),
        dict(delta_max={0: 0.1}),
        dict(delta_max={1: 0.0}),
        dict(delta_max={1: -0.1}),
        dict(delta_max={1: float("nan")}),
        dict(gamma_default=0.0),
        dict(gamma_default=float("nan")),
        dict(beta_default=-1.0),
        dict(beta_default=float("inf")),
        dict(performance_weight=0.0),
        dict(performance_weight=float("nan")),
        dict(fallback_top_weight=0.0),
        dict(epsilon=-0.01),
        dict(epsilon=float("nan")),
        dict(fallback_level_ratio=1.0),
        dict(fallback_level_ratio=0.5),
        dict(max_iter=0),
        dict(max_iter_in=0),
        dict(probe_iter=0),
        dict(primary_mu_in=0.0),
        dict(primary_mu_in=float("nan")),
    ],
)
def test_config_validate_rejects(kwargs):
    with pytest.raises(ValueError):
        FilterConfig(**kwargs).validate()
    with pytest.raises(ValueError):
        HierarchicalCBFFilter(7, FilterConfig(**kwargs))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(),
        dict(mode="cbf"),
        dict(gamma={0: 2.0, 1: 0.5}),
        dict(beta={1: 1e5, 3: 10.0}, delta_max={1: 0.6}),
        dict(gamma={np.int64(2): 1.0}),
        dict(epsilon=0.0),
    ],
)
def test_config_validate_accepts(kwargs):
    FilterConfig(**kwargs).validate()


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(working_set_rounds=0),
        dict(eps_abs=0.0),
        dict(eps_abs=-1e-7),
        dict(check_tolerance=-1.0),
        dict(fallback_level_ratio=float("nan")),
        dict(max_iter=1.5),
    ],
)
def test_config_validate_rejects_solver_settings(kwargs):
    with pytest.raises(ValueError):
        FilterConfig(**kwargs).validate()


# ---------------------------------------------------------------------------------------------
# QP objects are created once per shape and reused
# ---------------------------------------------------------------------------------------------


def test_qp_object_reused_across_cycles_point_robot():
    robot = PointRobot()
    filt = HierarchicalCBFFilter(3, FilterConfig(polish_guess=False, dual_active_set=False))  # every QP through ProxSuite
    rng = np.random.default_rng(7)
    statuses = set()
    for _ in range(60):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        obs = obstacles([d * rng.uniform(0.2, 0.4)], vel=[-d * rng.uniform(0.3, 0.6)], radii=[0.05])
        res = robot.solve(filt, d * rng.uniform(0.3, 0.9), obs)  # always pushes into the obstacle
        statuses.add(res.stage)
        assert robot.slack(obs, res.qdot)[0] >= -TOL
    assert statuses == {"primary"}
    assert len(filt._qps) == 1


def test_qp_objects_reused_across_cycles_fr3(fr3, pose):
    q, kin, lo, hi = pose
    ee = kin.sphere_positions[-1]
    step = SafetyStep(fr3, FilterConfig(polish_guess=False, dual_active_set=False))  # every QP through ProxSuite
    obs = obstacles([ee - 0.25 * Y, ee + 0.25 * Y], vel=[0.5 * Y, -0.5 * Y], prio=[0, 1])
    first = step(q, np.zeros(7), obs)
    qps = dict(step.filter._qps)
    assert len(qps) >= 1
    for k in range(40):
        res = step(q, np.zeros(7) + 1e-4 * k, obs)
        assert res.stage == first.stage
    assert step.filter._qps.keys() == qps.keys()
    assert all(step.filter._qps[key] is qp for key, qp in qps.items())


def _point_robot_problem(config: FilterConfig | None = None):
    """A point robot (identity Jacobian) with one head ahead: the QP has to act."""
    filt = HierarchicalCBFFilter(3, config or FilterConfig())
    args = dict(
        qdot_perf=np.array([0.5, 0.0, 0.0]),
        sphere_positions=np.zeros((1, 3)),
        sphere_jacobians=np.eye(3)[None],
        sphere_radii=np.array([0.05]),
        obstacles=obstacles([[0.3, 0.0, 0.0]], prio=[0]),
        qdot_lo=np.full(3, -1.0),
        qdot_hi=np.full(3, 1.0),
    )
    return filt, args


#: Every QP to ProxSuite (no guess, no dual active-set method): the tests below replace its solve.
PROXSUITE_ONLY = FilterConfig(polish_guess=False, dual_active_set=False)


def test_unconverged_but_feasible_iterate_is_used(monkeypatch):
    filt, args = _point_robot_problem(PROXSUITE_ONLY)
    reference = filt.solve(**args)
    assert reference.stage == "primary"
    # The solver gives up (e.g. the iteration cap) but its iterate satisfies every row.
    monkeypatch.setattr(filt, "_solve_qp", lambda *a, **k: (reference.qdot.copy(), False, 25, 1000))
    result = filt.solve(**args)
    assert result.stage == "primary" and result.status == "ok"
    np.testing.assert_allclose(result.qdot, reference.qdot)


def test_unconverged_infeasible_iterate_falls_back(monkeypatch):
    filt, args = _point_robot_problem(PROXSUITE_ONLY)
    # An iterate that drives straight into the head must not be accepted.
    monkeypatch.setattr(filt, "_solve_qp", lambda *a, **k: (np.array([1.0, 0.0, 0.0]), False, 25, 1000))
    result = filt.solve(**args)
    assert result.stage == "stop" and result.status == "infeasible"
    assert np.all(result.qdot == 0.0)


@pytest.mark.parametrize("kernels_on", [True, False])
def test_qp_counts_are_the_cycles_own(fr3, kernels_on):
    # qps / guessed / dual count one cycle's QPs: the same state solved again reports the same
    # counts (nothing carried over from the cycle before), a fast-path cycle after QP cycles
    # reports none, and the counts add up (guessed + dual <= posed).
    from hcbf.bench.filter import _random_state

    step = SafetyStep(fr3, FilterConfig(mode="lexicographic"))
    step.filter.use_kernels = kernels_on and step.filter.use_kernels
    rng = np.random.default_rng(8)
    counted = fast_after_qp = 0
    previous = None
    for _ in range(150):
        q, kin, qdot_perf, obstacles = _random_state(rng, fr3, 3)
        first = step(q, qdot_perf, obstacles, kin=kin)
        again = step(q, qdot_perf, obstacles, kin=kin)
        assert (again.qps, again.guessed, again.dual) == (first.qps, first.guessed, first.dual)
        assert first.guessed + first.dual <= first.qps
        if first.stage == "fast":
            assert first.qps == first.guessed == first.dual == 0
            fast_after_qp += previous is not None and previous.qps > 0
        counted += first.qps > 1
        previous = again
    assert counted > 10 and fast_after_qp > 5, (counted, fast_after_qp)
