"""The shaping stage: adversarial targets never break the limits libfranka checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.robot_bridge.fakes.fci import FciArm
from services.robot_bridge.shaping import MotionShaper, ShapingLimits
from shared.robot import braking, limits

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
LIM = ShapingLimits.fr3(9.9, 4950.0)


def run(targets, q0=Q0):
    """Shape ``targets`` (one per 1 ms, None = stop) through the fake FCI; returns arm, shaper."""
    shaper = MotionShaper(LIM)
    shaper.reset(q0)
    arm = FciArm(q0)
    arm.start_motion()
    for t in targets:
        s = shaper.step(t)
        assert np.all(np.isfinite(s.velocity))
        assert arm.cycle(s.velocity) == "", arm.error
    return arm, shaper


segment = st.tuples(
    st.integers(1, 300),
    st.one_of(
        st.none(),
        st.lists(st.floats(-6.0, 6.0), min_size=7, max_size=7),
        st.just([np.nan] * 7),
        st.sampled_from([list(limits.V_MAX), list(-limits.V_MAX)]),
    ),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(segment, min_size=1, max_size=8))
def test_any_target_sequence_gives_no_reflex_and_ends_at_rest(segments):
    targets = [None if t is None else np.array(t) for n, t in segments for _ in range(n)]
    stop_periods = int(np.ceil(LIM.full_speed_stop_time() / 1e-3)) + 2
    arm, shaper = run(targets + [None] * stop_periods)
    assert shaper.at_rest and arm.finish_motion() == ""
    assert np.all(arm.max_abs_acc <= 9.9 + 1e-9) and np.all(arm.max_abs_jerk <= 4950.0 + 1e-6)


def test_reversals_at_full_speed_and_near_the_joint_limits():
    fwd, back = limits.V_MAX.copy(), -limits.V_MAX.copy()
    targets = ([fwd] * 700 + [back] * 700) * 3
    near = np.array([2.6, 1.7, 2.8, -0.3, 2.7, 4.4, 2.9])  # each joint close to its upper limit
    arm, shaper = run(targets + [None] * 600, q0=near)
    assert shaper.at_rest
    assert np.all(arm.q_d <= limits.Q_MAX) and np.all(arm.q_d >= limits.Q_MIN)


def test_stop_from_full_speed_takes_the_minimum_time():
    shaper = MotionShaper(LIM)
    shaper.reset(np.zeros(7), velocity=np.full(7, 1.0))
    shaper.limits = ShapingLimits(LIM.v_max, LIM.a_max, LIM.j_max, position_limits=False)
    expected = float(braking.stop_time(1.0, 0.0, 9.9, 4950.0))
    n = 0
    while not shaper.at_rest:
        shaper.step(None)
        n += 1
    assert n * 1e-3 == pytest.approx(expected, abs=1.5e-3)


def test_limits_are_never_above_the_fr3():
    with pytest.raises(ValueError, match="max_acceleration"):
        ShapingLimits.fr3(max_acceleration=11.0)
    with pytest.raises(ValueError, match="max_jerk"):
        ShapingLimits.fr3(max_jerk=5001.0)


def _pair(q0=Q0):
    fast, ref = MotionShaper(LIM), MotionShaper(LIM)
    ref.use_kernels = False
    ref.hold_fast_path = False
    fast.reset(q0)
    ref.reset(q0)
    return fast, ref


def _same_stream(targets, q0=Q0):
    fast, ref = _pair(q0)
    for t in targets:
        a, b = fast.step(t), ref.step(t)
        for name in ("velocity", "acceleration", "position", "target"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert fast.fallbacks == ref.fallbacks
    return fast


@pytest.mark.skipif(not MotionShaper(LIM).use_kernels, reason="numba kernels disabled (HCBF_KERNELS=0 or no numba)")
def test_compiled_target_bounds_equal_the_reference_bit_for_bit():
    rng = np.random.default_rng(3)
    shaper = MotionShaper(LIM)
    for k in range(20_000):
        shaper.position = rng.uniform(limits.Q_MIN - 0.1, limits.Q_MAX + 0.1)
        shaper.velocity = rng.uniform(-1, 1, 7) * LIM.v_max * (k % 3 != 0)
        shaper.acceleration = rng.uniform(-1, 1, 7) * LIM.a_max * (k % 4 != 0)
        shaper.velocity[k % 7] = 0.0
        lo, hi = shaper.target_bounds()
        lo_ref, hi_ref = shaper.target_bounds_reference()
        assert np.array_equal(lo, lo_ref) and np.array_equal(hi, hi_ref), (shaper.position, shaper.velocity)


@settings(max_examples=40, deadline=None)
@given(st.lists(segment, min_size=1, max_size=8))
def test_held_periods_and_kernels_give_the_reference_stream_bit_for_bit(segments):
    """The hold fast path (no ruckig call at the target) and the compiled bounds change no bit
    of the stream: the same commands, accelerations and positions as ruckig + NumPy."""
    targets = [None if t is None else np.array(t) for n, t in segments for _ in range(n)]
    _same_stream(targets + [None] * 300)


def test_a_steady_target_is_held_without_ruckig_and_a_new_one_is_followed():
    near = np.array([2.6, 1.7, 2.8, -0.3, 2.7, 4.4, 2.9])  # close to the upper limits: the box shrinks
    targets = [np.full(7, 0.3)] * 400 + [np.full(7, -0.2)] * 400 + [None] * 400
    fast = _same_stream(targets)
    assert fast.holds > 600 and fast.at_rest
    fast = _same_stream([limits.V_MAX.copy()] * 800 + [None] * 600, q0=near)
    assert fast.at_rest


@pytest.mark.parametrize("field", ["a_max", "j_max"])
def test_a_shaper_with_a_non_positive_or_non_finite_limit_is_refused_at_construction(field):
    for bad in (np.zeros(7), np.full(7, np.nan), np.ones(3)):
        kw = {"v_max": LIM.v_max, "a_max": LIM.a_max, "j_max": LIM.j_max, field: bad}
        with pytest.raises(ValueError, match=field):
            MotionShaper(ShapingLimits(**kw))


class _BrokenRuckig:
    """ruckig that raises, then answers non-finite values, then a state that is not its own."""

    def __init__(self, otg) -> None:
        self.otg = otg
        self.calls = 0

    def update(self, inp, out):
        self.calls += 1
        if self.calls % 3 == 1:
            raise RuntimeError("ruckig: invalid input")
        result = self.otg.update(inp, out)
        if self.calls % 3 == 2:
            out.new_velocity = [float("nan")] * 7
        return result


def test_a_failing_ruckig_falls_back_to_the_braking_profile_as_the_reference_does():
    fast, ref = _pair()
    ref.hold_fast_path = True  # the same periods call ruckig, so both see the same failures
    fast._otg, ref._otg = _BrokenRuckig(fast._otg), _BrokenRuckig(ref._otg)
    targets = [np.full(7, 0.4)] * 60 + [np.full(7, -0.3)] * 60 + [None] * 200
    for t in targets:
        a, b = fast.step(t), ref.step(t)
        for name in ("velocity", "acceleration", "position", "target"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
        assert np.all(np.isfinite(a.velocity))
    assert fast.fallbacks == ref.fallbacks > 50


@pytest.mark.skipif(not MotionShaper(LIM).use_kernels, reason="numba kernels disabled (HCBF_KERNELS=0 or no numba)")
def test_decoded_and_odd_targets_give_the_reference_stream_with_one_compiled_signature():
    from shared.robot import kernels

    ro = np.full(7, 0.3)
    ro.flags.writeable = False  # as a zero-copy decoded array would be
    wide = np.linspace(-0.5, 0.5, 14)
    odd = [ro] * 50 + [wide[::2]] * 50 + [[0.2] * 7] * 50 + [np.ones(3)] * 50 + [np.full(7, np.inf)] * 20
    _same_stream(odd + [None] * 300)
    for kernel in (kernels.shaping_target, kernels.shaping_settle):
        assert len(kernel.signatures) == 1, (kernel, kernel.signatures)


def test_a_sample_owns_its_arrays():
    shaper = MotionShaper(LIM)
    shaper.reset(Q0)
    s = shaper.step(np.full(7, 0.5))
    v = shaper.velocity.copy()
    s.velocity[:] = 99.0
    s.position[:] = 99.0
    assert np.array_equal(shaper.velocity, v) and not np.any(shaper.position == 99.0)
