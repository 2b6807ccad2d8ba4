"""The acceleration-aware barrier (``services.safety.filter.braking_reduction``) and what it buys.

* the reduction is the row's jerk-limited stopping distance, zero for opening rows and for rows
  no joint can brake, and it only ever tightens a row;
* closed loop, a fast hand (priority 0, 1.5 m/s, 30 Hz camera 100 ms late, reaction-time
  margin; ``hcbf/scenarios/fast_hand.yaml``): with the velocity-level barrier the hand touches
  the real robot surface, with the acceleration-aware barrier it does not;
* Table 3 easy seed 67, the one run where the hierarchical filter violated red in 100 seeds:
  red is violated only at steps where no joint velocity in the box satisfies red's rows (LP), in
  every mode: the strict level is never given up while it is feasible. (That red becomes
  infeasible there at all is kinematic: the arm is pinned against red at a link sphere whose
  mobility along red's normal vanishes; the LP is infeasible under the velocity limits alone a
  few steps later, so no barrier on this sphere model can keep it. docs/results.md.)
"""

from __future__ import annotations

import numpy as np
import pytest

from services.safety.barrier import SphereObstacles
from services.safety.filter import FilterConfig, HierarchicalCBFFilter, braking_reduction
from shared.robot import braking
from shared.robot.geometry import GeometryState

P = np.zeros((1, 3))
J = np.eye(3)[None]
R = np.array([0.05])


def _rows(filt, obs, dq):
    return filt.cycle_rows(GeometryState.spheres(P, J, R), obs, dq, 10.0, 5000.0)


def test_reduction_is_the_rows_stopping_distance():
    # Point robot moving at +0.8 m/s towards a static head at +x (h = 0.2 m): v_c = 0.8,
    # a_r = 0.5 * 10 = 5 m/s^2, j_r = 2500.
    obs = SphereObstacles(np.array([[0.3, 0.0, 0.0]]), np.zeros((1, 3)), np.array([0.05]), np.array([0]))
    filt = HierarchicalCBFFilter(3, FilterConfig(epsilon=0.0, acceleration_aware={0: True}))
    plain = HierarchicalCBFFilter(3, FilterConfig(epsilon=0.0, acceleration_aware={}))  # velocity level
    dq = np.array([0.8, 0.0, 0.0])
    rows, _ = _rows(filt, obs, dq)
    ref, _ = _rows(plain, obs, dq)
    d = float(braking.stop_distance(0.8, 0.0, 5.0, 2500.0))
    assert d == pytest.approx(0.8**2 / (2 * 5.0) + 0.8 * 5.0 / 2500.0 / 2, rel=1e-9)
    np.testing.assert_allclose(rows.lower - ref.lower, [1.0 * d])  # gamma 1
    np.testing.assert_array_equal(rows.C, ref.C)
    # moving away: nothing to brake
    away, _ = _rows(filt, obs, -dq)
    np.testing.assert_allclose(away.lower, _rows(plain, obs, -dq)[0].lower)
    # the obstacle's approach counts too (the robot must reach its speed to keep clear)
    moving = SphereObstacles(np.array([[0.3, 0.0, 0.0]]), np.array([[-0.5, 0.0, 0.0]]), np.array([0.05]), np.array([0]))
    red = braking_reduction(_rows(plain, moving, None)[0], moving, None, 10.0, 5000.0, 0.5)
    assert red[0] == pytest.approx(float(braking.stop_distance(0.5, 0.0, 5.0, 2500.0)))


def test_an_approach_faster_than_the_row_can_open_counts_only_up_to_its_escape_speed():
    # The point robot opens the row at most at v_max = 0.3 m/s: a head closing at 0.5 m/s cannot
    # be outrun, so the row is reduced by the distance to reach 0.3 m/s, not 0.5 m/s.
    moving = SphereObstacles(np.array([[0.3, 0.0, 0.0]]), np.array([[-0.5, 0.0, 0.0]]), np.array([0.05]), np.array([0]))
    plain = HierarchicalCBFFilter(3, FilterConfig(epsilon=0.0, acceleration_aware={}))
    rows = _rows(plain, moving, None)[0]
    capped = braking_reduction(rows, moving, None, 10.0, 5000.0, 0.5, v_max=0.3)
    assert capped[0] == pytest.approx(float(braking.stop_distance(0.3, 0.0, 5.0, 2500.0)))
    fast = braking_reduction(rows, moving, None, 10.0, 5000.0, 0.5, v_max=2.0)
    assert fast[0] == pytest.approx(float(braking.stop_distance(0.5, 0.0, 5.0, 2500.0)))
    # the robot already opening at 0.2 m/s: only the remaining 0.1 m/s needs reaching
    rest = braking_reduction(rows, moving, np.array([-0.2, 0.0, 0.0]), 10.0, 5000.0, 0.5, v_max=0.3)
    assert rest[0] == pytest.approx(float(braking.stop_distance_from_cruise(np.array([0.1]), np.array([5.0]),
                                                                             np.array([2500.0]))[0]))


def test_reduction_only_tightens_and_ignores_unactuated_rows():
    rng = np.random.default_rng(3)
    Js = rng.normal(size=(4, 3, 5))
    Js[0] = 0.0  # a primitive on the fixed base
    geometry = GeometryState.spheres(rng.normal(size=(4, 3)), Js, np.full(4, 0.05))
    obs = SphereObstacles(rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), np.full(3, 0.05), np.array([0, 1, 2]))
    dq = rng.normal(size=5)
    on = HierarchicalCBFFilter(5, FilterConfig(acceleration_aware={0: True, 1: True, 2: True}))
    off = HierarchicalCBFFilter(5, FilterConfig(acceleration_aware={}))
    a, lv = on.cycle_rows(geometry, obs, dq)
    b, _ = off.cycle_rows(geometry, obs, dq)
    assert np.all(a.lower >= b.lower)
    fixed = ~a.actuated
    assert fixed.any()
    np.testing.assert_array_equal(a.lower[fixed], b.lower[fixed])
    # per level: {0: True} (the default) touches level 0 only; {} touches nothing
    c, _ = HierarchicalCBFFilter(5, FilterConfig(acceleration_aware={0: True})).cycle_rows(geometry, obs, dq)
    np.testing.assert_array_equal(c.lower[lv != 0], b.lower[lv != 0])
    d, _ = HierarchicalCBFFilter(5, FilterConfig()).cycle_rows(geometry, obs, dq)
    np.testing.assert_array_equal(d.lower, c.lower)


def _fast_hand(braking_on: bool) -> float:
    from hcbf.eval.fast_hand import run_one

    r = run_one({"speed": 1.5, "latency": 0.1, "stop_x": 0.45, "margin": "reaction", "braking": braking_on,
                 "method": "hcbf"})
    return r["d_ref"]


def test_fast_hand_touches_without_and_not_with_the_acceleration_aware_barrier():
    assert _fast_hand(False) < 0.0  # the velocity-level barrier lets the hand touch the robot
    assert _fast_hand(True) > 0.0  # braking early enough keeps it clear


@pytest.mark.parametrize("method", ["hcbf", "lexicographic"])
def test_easy_seed_67_red_only_violated_where_no_velocity_can_keep_it(method):
    from hcbf.eval import table3
    from hcbf.eval.config import load_config

    cfg = load_config()["table3"]
    cfg["duration"] = 9.0  # red is lost between t = 7.5 and 9 s
    out = table3.run_one({"scenario": "easy", "method": method, "seed": 67, "cfg": cfg})
    row, detail = out["row"], out["detail"]
    assert row["violated"]["red"]  # still lost (kinematics, see module doc) ...
    assert detail["strict_violated_steps"] > 0
    assert row["red_violated_feasible"] == 0  # ... but never while an LP finds red satisfiable
