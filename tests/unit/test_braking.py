"""The braking model (shared.robot.braking) against ruckig's velocity interface and physics."""

from __future__ import annotations

import numpy as np
import pytest
import ruckig
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.robot import braking

A, J = 9.9, 4950.0


def ruckig_stop(v: float, a: float) -> tuple[float, float]:
    otg = ruckig.Ruckig(1, 0.001)
    inp, out = ruckig.InputParameter(1), ruckig.OutputParameter(1)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v], [a]
    inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [10.0], [A], [J]
    otg.update(inp, out)
    T = out.trajectory.duration
    return T, out.trajectory.at_time(T)[0][0]


@settings(max_examples=200, deadline=None)
@given(st.floats(-5.26, 5.26), st.floats(-A, A))
def test_stop_time_and_distance_equal_ruckigs_minimum_time_profile(v, a):
    T, p = ruckig_stop(v, a)
    assert braking.stop_time(v, a, A, J) == pytest.approx(T, abs=1e-9)
    assert braking.stop_distance(v, a, A, J) == pytest.approx(p, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.floats(-5.26, 5.26), st.floats(-A, A))
def test_the_profile_respects_the_limits_and_ends_at_rest(v, a):
    prof = braking.stop_profile(v, a, A, J)
    assert np.all(prof.durations >= 0) and np.all(np.abs(prof.jerks) <= J)
    ts = np.linspace(0, float(prof.time), 200)
    accs = np.array([prof.evaluate(t)[2] for t in ts])
    assert np.all(np.abs(accs) <= A + 1e-9)
    _, v_end, a_end = prof.evaluate(float(prof.time) + 1e-9)
    assert v_end == 0 and a_end == 0


def test_known_values_and_vectorisation():
    v = np.array([5.26, -2.62, 0.0, 0.005])
    t = braking.stop_time(v, 0.0, A, J)
    assert t[0] == pytest.approx(5.26 / A + A / J)  # plateau: v / a + a / j
    assert t[2] == 0.0
    assert t[3] == pytest.approx(2 * np.sqrt(0.005 / J))  # no plateau: 2 sqrt(v / j)
    d = braking.stop_distance(v, 0.0, A, J)
    assert d[0] > 0 and d[1] < 0 and d[2] == 0
    assert d[0] == pytest.approx(5.26 * t[0] / 2, rel=1e-9)  # symmetric profile: v T / 2


def test_settle_reach():
    assert braking.settle_reach(0.004, A, J) == pytest.approx(A * (0.004 - A / J))
    assert braking.settle_reach(0.001, A, J) == pytest.approx(J * 0.001**2 / 4)
    assert braking.settle_reach(0.0, A, J) == 0.0
    with pytest.raises(ValueError):
        braking.settle_reach(-1.0)


def test_bad_limits_and_inputs_are_errors():
    with pytest.raises(ValueError):
        braking.stop_time(1.0, 0.0, 0.0, J)
    with pytest.raises(ValueError):
        braking.stop_time(np.nan, 0.0, A, J)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.floats(-3.0, 3.0), st.floats(0.05, 20.0), st.floats(10.0, 10000.0))
def test_closed_form_from_cruise_equals_the_profile(v, a_max, j_max):
    np.testing.assert_allclose(braking.stop_distance_from_cruise(v, a_max, j_max),
                               braking.stop_distance(v, 0.0, a_max, j_max), rtol=1e-9, atol=1e-12)
