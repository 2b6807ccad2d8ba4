"""Metric definitions of the evaluation (hcbf.eval.metrics) on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hcbf.eval import metrics


# -- RMSE ---------------------------------------------------------------------------------------
def test_rmse_is_root_mean_of_squared_error_norms():
    # ||(3, 4, 0)|| = 5 and 0: sqrt((25 + 0) / 2)
    assert metrics.rmse(np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])) == pytest.approx(math.sqrt(12.5))
    # constant 1 cm error on one axis -> 1 cm
    assert metrics.rmse(np.tile([0.0, 0.01, 0.0], (7, 1))) == pytest.approx(0.01)
    assert metrics.rmse(np.zeros((0, 3))) == 0.0


def test_rmse_matches_the_simulation_definition():
    """Our RMSE of the recorded errors equals hcbf.sim's reported rmse on a real run."""
    from hcbf.sim import run_simulation
    from services.scenario import builtin_scenario

    errs = []
    res = run_simulation(builtin_scenario("hard", 3), "hcbf", seed=3, duration=0.5,
                         on_step=lambda r: errs.append(r.ee - r.p_des))
    assert metrics.rmse(np.array(errs)) == pytest.approx(res.rmse, rel=1e-12)


# -- d_min ----------------------------------------------------------------------------------------
def test_surface_distance_and_d_min_hand_computed():
    # robot spheres at the origin (R 0.1) and at (0, 0, 1) (R 0.2); obstacle at (1, 0, 0) with R 0.2
    P = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    R = np.array([0.1, 0.2])
    O = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.5]])
    d = metrics.surface_distance(P, R, O, np.array([0.2, 0.1]))
    # obstacle 0: min(1 - 0.3, sqrt(2) - 0.4) = 0.7; obstacle 1: min(1.5 - 0.2, 0.5 - 0.3) = 0.2
    assert d == pytest.approx([0.7, 0.2])
    # d_min of a series is the smallest value, per column; penetration is negative
    assert metrics.d_min(np.array([0.3, -0.02, 0.1])) == pytest.approx(-0.02)
    assert metrics.d_min(np.array([[0.3, 0.5], [0.2, 0.6]])) == pytest.approx([0.2, 0.5])


def test_surface_distance_agrees_with_the_simulation():
    from hcbf.sim import surface_distances
    from services.safety.barrier import SphereObstacles
    from shared.robot.model import RobotModel

    model = RobotModel()
    kin = model.compute(np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]))
    obs = SphereObstacles(np.array([[0.6, 0.1, 0.4], [0.2, -0.3, 0.9]]), np.zeros((2, 3)), np.array([0.1, 0.05]),
                          np.array([0, 1]))
    ours = metrics.surface_distance(kin.sphere_positions, kin.sphere_radii, obs.positions, obs.radii)
    assert ours == pytest.approx(surface_distances(kin, obs))


# -- Eq. 16 -------------------------------------------------------------------------------------
def test_relative_velocity_eq16_hand_computed():
    rv = metrics.relative_velocity
    # end effector moving straight at a still body part 1 m away at 1 m/s: -1 (approaching)
    assert rv([1, 0, 0], [-1, 0, 0], [0, 0, 0], [0, 0, 0]) == pytest.approx(-1.0)
    # body part also approaching at 0.5 m/s: -1.5
    assert rv([1, 0, 0], [-1, 0, 0], [0, 0, 0], [0.5, 0, 0]) == pytest.approx(-1.5)
    # moving apart: positive; perpendicular motion: 0; common motion: 0
    assert rv([1, 0, 0], [2, 0, 0], [0, 0, 0], [0, 0, 0]) == pytest.approx(2.0)
    assert rv([1, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0]) == pytest.approx(0.0)
    assert rv([1, 0, 0], [0.3, 0.2, 0], [0, 0, 0], [0.3, 0.2, 0]) == pytest.approx(0.0)
    # 3-4-5: dp = (3, 4, 0), dv = (1, 1, 0): (3 + 4) / 5 = 1.4
    assert rv([3, 4, 0], [1, 1, 0], [0, 0, 0], [0, 0, 0]) == pytest.approx(1.4)
    # series form, and a zero distance gives 0 instead of NaN
    out = rv(np.array([[1.0, 0, 0], [0, 0, 0]]), np.array([[-1.0, 0, 0], [1, 0, 0]]), np.zeros((2, 3)), np.zeros((2, 3)))
    assert out == pytest.approx([-1.0, 0.0])


def test_table1_selection_is_d_below_threshold_or_approaching():
    d = np.array([0.5, 0.7, 0.8, 0.55])
    v = np.array([0.1, -0.2, 0.3, -0.1])
    # selected: 0 (d < 0.6), 1 (v < 0), 3 (both); not 2
    mean_d, mean_v, n = metrics.table1_means(d, v, 0.6)
    assert n == 3
    assert mean_d == pytest.approx((0.5 + 0.7 + 0.55) / 3)
    assert mean_v == pytest.approx((0.1 - 0.2 - 0.1) / 3)
    # Fig. 10's ROI is the conjunction
    assert metrics.roi_mask(d, v, 0.6, "and").tolist() == [False, False, False, True]
    # nothing selected -> NaN, 0
    md, mv, n = metrics.table1_means(np.array([0.9]), np.array([0.1]))
    assert n == 0 and math.isnan(md) and math.isnan(mv)


# -- convex hull ----------------------------------------------------------------------------------
def test_hull_area_hand_computed():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.2, 0.7]], dtype=float)
    assert metrics.hull_area(square) == pytest.approx(1.0)
    assert metrics.hull_area(np.array([[0, 0], [1, 0], [0, 1]], dtype=float)) == pytest.approx(0.5)
    # a (distance, v_rel) triangle: base 0.4 m along d, height 0.5 m/s -> 0.1 m * m/s
    assert metrics.hull_area(np.array([[0.2, 0.0], [0.6, 0.0], [0.4, -0.5]])) == pytest.approx(0.1)
    # degenerate: collinear, too few, repeated points
    assert metrics.hull_area(np.array([[0, 0], [1, 1], [2, 2]], dtype=float)) == 0.0
    assert metrics.hull_area(np.array([[0, 0], [1, 1]], dtype=float)) == 0.0
    assert metrics.hull_area(np.array([[1, 1]] * 5, dtype=float)) == 0.0
    poly = metrics.hull_vertices(square)
    assert len(poly) == 5 and np.allclose(poly[0], poly[-1])


# -- confidence intervals ------------------------------------------------------------------------
def test_wilson_interval_hand_computed():
    z2 = 1.959963984540054 ** 2
    lo, hi = metrics.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(z2 / (10 + z2))  # = 0.2775
    lo, hi = metrics.wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    lo, hi = metrics.wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(10 / (10 + z2))
    assert metrics.wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        metrics.wilson_interval(11, 10)


def test_clopper_pearson_interval_hand_computed():
    lo, hi = metrics.clopper_pearson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** 0.1, rel=1e-9)  # = 0.3085
    lo, hi = metrics.clopper_pearson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** 0.1, rel=1e-9)
    lo, hi = metrics.clopper_pearson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.1871, 0.8129), abs=1e-4)
    # exact interval is never narrower than Wilson's at the extremes
    assert metrics.clopper_pearson_interval(0, 30)[1] >= metrics.wilson_interval(0, 30)[1]


def test_lp_margin_of_the_feasibility_checks():
    from hcbf.eval.coverage import lp_margin

    C = np.array([[1.0, 0.0]])
    lo, hi = np.zeros(2), np.ones(2)
    # x0 >= 0.5 in [0, 1]: the largest uniform slack is 1 - 0.5
    assert lp_margin(C, np.array([0.5]), lo, hi) == pytest.approx(0.5)
    # x0 >= 2 in [0, 1]: short by 1
    assert lp_margin(C, np.array([2.0]), lo, hi) == pytest.approx(-1.0)
    # opposing rows x0 >= 0.6 and -x0 >= -0.5 (x0 <= 0.5): short by 0.05 each
    C2 = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert lp_margin(C2, np.array([0.6, -0.5]), lo, hi) == pytest.approx(-0.05)
