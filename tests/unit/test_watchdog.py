"""The bridge's watchdog and rate limiter on their own (no transport, no clock)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.robot_bridge.watchdog import MODES, RateLimiter, Watchdog, check_command
from shared.robot import limits

DT = 1e-3  # the FR3 control period
DT_NS = 1_000_000
TIMEOUT_S = 0.05
STEP = 10.0 * DT  # a_max * dt = 0.01 rad/s per period on the FR3


def make_watchdog(timeout_s: float = TIMEOUT_S) -> Watchdog:
    return Watchdog(limits.V_MAX, limits.A_MAX, DT, timeout_s)


def run(wd: Watchdog, start_ns: int, periods: int):
    """Step ``periods`` times from ``start_ns``; returns the list of WatchdogSteps."""
    return [wd.step(start_ns + k * DT_NS) for k in range(periods)]


def assert_limits(outputs: list[np.ndarray], initial: np.ndarray | None = None) -> None:
    prev = np.zeros(7) if initial is None else initial
    for out in outputs:
        assert np.all(np.abs(out) <= limits.V_MAX + 1e-12), out
        assert np.all(np.abs(out - prev) <= limits.A_MAX * DT + 1e-12), (out, prev)
        prev = out


# ---- RateLimiter --------------------------------------------------------------------------


def test_limiter_ramps_to_a_target_and_then_holds_it_exactly():
    lim = RateLimiter(limits.V_MAX, limits.A_MAX, DT)
    target = np.array([0.5, -0.25, 0.0, 0.105, 0.0, 0.0, 0.001])
    outs = [lim.step(target) for _ in range(60)]
    assert_limits(outs)
    np.testing.assert_allclose(outs[0], np.clip(target, -STEP, STEP))
    # max |target| / (a_max dt) = 50 periods, then exactly the target
    assert not np.array_equal(outs[48], target)
    assert np.array_equal(outs[49], target) and np.array_equal(outs[-1], target)


def test_limiter_clips_to_the_velocity_limits():
    lim = RateLimiter(limits.V_MAX, limits.A_MAX, DT)
    target = 10.0 * limits.V_MAX
    outs = [lim.step(target) for _ in range(600)]
    assert_limits(outs)
    np.testing.assert_array_equal(outs[-1], limits.V_MAX)


def test_limiter_reaches_zero_exactly_and_reports_time_to_rest():
    lim = RateLimiter(limits.V_MAX, limits.A_MAX, DT, initial=np.array([1.0, -0.5, 0, 0, 0.0123, 0, 0]))
    assert lim.time_to_rest() == pytest.approx(0.1)
    assert lim.periods_to_rest() == 100
    outs = [lim.step(np.zeros(7)) for _ in range(100)]
    assert_limits(outs, initial=np.array([1.0, -0.5, 0, 0, 0.0123, 0, 0]))
    assert lim.at_rest and not np.any(outs[-1]) and np.any(outs[-2])
    assert lim.time_to_rest() == 0.0


def test_limiter_output_is_a_copy():
    lim = RateLimiter(limits.V_MAX, limits.A_MAX, DT)
    out = lim.step(np.ones(7))
    out[:] = 99.0
    assert np.all(lim.output == STEP)


def test_limiter_rejects_bad_parameters():
    with pytest.raises(ValueError):
        RateLimiter(limits.V_MAX, limits.A_MAX, 0.0)
    with pytest.raises(ValueError):
        RateLimiter(limits.V_MAX, -1.0, DT)
    with pytest.raises(ValueError):
        RateLimiter(limits.V_MAX, np.ones(3), DT)
    with pytest.raises(ValueError, match="non-finite"):
        RateLimiter(limits.V_MAX, limits.A_MAX, DT).reset(np.full(7, np.nan))


# ---- Watchdog: fresh commands ---------------------------------------------------------------


def test_fresh_command_passes_after_rate_limiting():
    wd = make_watchdog()
    cmd = np.array([0.3, -0.2, 0.1, 0.0, 0.05, -0.05, 0.2])
    t0 = 1_000_000_000
    assert wd.offer(cmd, t0) == ""
    steps = run(wd, t0, 40)  # every step within the 50 ms timeout
    assert all(s.fresh and s.mode == "moving" for s in steps)
    assert_limits([s.qdot for s in steps])
    assert np.array_equal(steps[29].qdot, cmd)  # 0.3 / 0.01 = 30 periods
    assert np.array_equal(steps[-1].qdot, cmd)
    np.testing.assert_array_equal(steps[0].target, cmd)
    assert steps[-1].age_s == pytest.approx(0.039)


def test_a_new_command_changes_the_target_smoothly():
    wd = make_watchdog()
    t = 0
    wd.offer(np.full(7, 0.2), t)
    outs = [s.qdot for s in run(wd, t, 30)]
    t += 30 * DT_NS
    wd.offer(np.full(7, -0.2), t)  # reversal: 40 periods at the acceleration limit
    outs += [s.qdot for s in run(wd, t, 45)]
    assert_limits(outs)
    assert np.allclose(outs[29], 0.2)
    assert np.allclose(outs[30 + 39], -0.2)


# ---- Watchdog: stale commands -----------------------------------------------------------------


@pytest.mark.parametrize("speed", [0.01, 0.5, 1.0, 2.62])
def test_stale_command_decelerates_to_zero_within_the_bound(speed):
    wd = make_watchdog()
    cmd = np.array([speed, -speed, 0.5 * speed, 0.0, speed, 0.0, -0.25 * speed])
    ramp_up = int(math.ceil(speed / STEP - 1e-9))
    t = 0
    for _ in range(ramp_up):  # a command every period (longer ramps outlast the timeout)
        wd.offer(cmd, t)
        s = wd.step(t)
        t += DT_NS
    assert np.allclose(s.qdot, cmd)
    last_recv = t - DT_NS
    # no more commands: fresh until the timeout, then stale
    while True:
        s = wd.step(t)
        if not s.fresh:
            break
        t += DT_NS
    assert t - last_recv == TIMEOUT_S * 1e9 + DT_NS  # first stale period: age > timeout
    stale_start = t
    outs = [s.qdot]
    modes = [s.mode]
    while np.any(outs[-1]):
        t += DT_NS
        s = wd.step(t)
        outs.append(s.qdot)
        modes.append(s.mode)
        assert len(outs) < 10_000
    decel_s = (t - stale_start) / 1e9
    bound = np.max(np.abs(cmd)) / 10.0 + DT
    assert decel_s <= bound + 1e-12, (decel_s, bound)
    assert_limits(outs, initial=cmd)
    assert all(m == "stopping" for m in modes[:-1]) and modes[-1] == "stopped"
    # and it stays at rest
    assert all(s.mode == "stopped" and not np.any(s.qdot) for s in run(wd, t + DT_NS, 20))


def test_decelerating_from_top_speed_takes_max_speed_over_a_max():
    wd = make_watchdog()
    wd.limiter.reset(limits.V_MAX)  # e.g. the arm was at full speed on every joint
    assert wd.limiter.time_to_rest() == pytest.approx(5.26 / 10.0)
    assert wd.limiter.periods_to_rest() == 526
    steps = run(wd, 0, 600)  # no command at all: target zero
    periods = 1 + next(k for k, s in enumerate(steps) if not np.any(s.qdot))
    assert 526 <= periods <= 527  # 5.26 / 0.01, plus at most one period of float round-off
    assert steps[0].mode == "stopping" and steps[periods - 1].mode == "stopped"
    assert_limits([s.qdot for s in steps], initial=limits.V_MAX)


def test_no_command_ever_means_stopped_at_zero():
    wd = make_watchdog()
    for s in run(wd, 123, 10):
        assert s.mode == "stopped" and not s.fresh and s.age_s == math.inf
        assert not np.any(s.qdot)
    assert not wd.has_command


def test_timeout_boundary_is_inclusive():
    wd = make_watchdog(timeout_s=0.05)
    wd.offer(np.full(7, 0.005), 1_000)
    assert wd.is_fresh(1_000 + 50_000_000)  # age == timeout: still fresh
    assert not wd.is_fresh(1_000 + 50_000_001)  # one nanosecond later: stale
    s_fresh = wd.step(1_000 + 50_000_000)
    assert s_fresh.fresh and s_fresh.mode == "moving" and np.allclose(s_fresh.qdot, 0.005)
    s_stale = wd.step(1_000 + 50_000_001)
    assert not s_stale.fresh and s_stale.mode == "stopped"  # 0.005 < one step: at rest at once
    assert s_stale.age_s == pytest.approx(0.050000001)


def test_a_command_that_arrived_after_now_counts_as_fresh():
    # The loop reads the clock, then polls: a message can arrive in between.
    wd = make_watchdog()
    wd.offer(np.full(7, 0.1), 2_000_000)
    s = wd.step(1_999_000)
    assert s.fresh and s.age_s == 0.0


# ---- Watchdog: bad commands ------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad, kind",
    [
        (np.array([np.nan, 0, 0, 0, 0, 0, 0]), "non_finite"),
        (np.array([np.inf, 0, 0, 0, 0, 0, 0]), "non_finite"),
        (np.zeros(6), "shape"),
        (np.zeros((7, 1)), "shape"),
        ("fast", "shape"),
        (None, "shape"),
    ],
)
def test_bad_commands_never_reach_the_limiter(bad, kind):
    wd = make_watchdog()
    good = np.full(7, 0.05)
    assert wd.offer(good, 0) == ""
    run(wd, 0, 10)
    before = wd.output
    why = wd.offer(bad, 10 * DT_NS)
    assert why, "a bad command must be rejected with a reason"
    assert wd.rejected == {kind: 1} and wd.accepted == 1
    # the good command keeps being followed and keeps ageing from its own arrival time
    s = wd.step(10 * DT_NS)
    assert np.all(np.isfinite(s.qdot)) and np.array_equal(s.target, good)
    assert np.all(np.abs(s.qdot - before) <= STEP + 1e-12)
    assert not wd.step(TIMEOUT_S * 1e9 + DT_NS).fresh  # stale on the good command's clock


def test_check_command():
    v, why = check_command([0.1] * 7, 7)
    assert why == "" and v.dtype == float and v.shape == (7,)
    assert check_command([0.1] * 8, 7)[0] is None
    assert "non-finite" in check_command([float("nan")] * 7, 7)[1]


def test_halt_forgets_the_command_and_ignores_new_ones():
    wd = make_watchdog()
    wd.offer(np.full(7, 0.1), 0)
    run(wd, 0, 10)
    wd.halt()
    assert wd.halted
    assert wd.offer(np.full(7, 0.1), 10 * DT_NS)  # rejected
    assert wd.rejected == {"halted": 1}
    steps = run(wd, 10 * DT_NS, 12)
    assert steps[0].mode == "stopping" and not steps[0].fresh
    assert steps[-1].mode == "stopped" and not np.any(steps[-1].qdot)


def test_modes():
    assert set(MODES) == {"moving", "stopping", "stopped"}
    wd = make_watchdog()
    assert wd.step(0).mode == "stopped"  # nothing yet
    wd.offer(np.zeros(7), 0)
    assert wd.step(0).mode == "stopped"  # a fresh zero command at rest
    wd.offer(np.full(7, 0.02), DT_NS)
    assert [s.mode for s in run(wd, DT_NS, 3)] == ["moving"] * 3
    wd.offer(np.zeros(7), 4 * DT_NS)  # asked to stop: moving until at rest, then stopped
    assert [s.mode for s in run(wd, 4 * DT_NS, 3)] == ["moving", "stopped", "stopped"]
    wd.offer(np.full(7, 0.02), 7 * DT_NS)
    run(wd, 7 * DT_NS, 3)
    late = 7 * DT_NS + int(TIMEOUT_S * 1e9) + 1
    assert [s.mode for s in run(wd, late, 3)] == ["stopping", "stopped", "stopped"]


def test_watchdog_rejects_bad_timeout():
    with pytest.raises(ValueError):
        Watchdog(limits.V_MAX, limits.A_MAX, DT, 0.0)
    with pytest.raises(ValueError):
        Watchdog(limits.V_MAX, limits.A_MAX, DT, float("nan"))


# ---- invariants under arbitrary command streams -----------------------------------------------

_command = st.lists(st.floats(-20.0, 20.0, allow_nan=False), min_size=7, max_size=7)
_event = st.tuples(st.integers(0, 120), st.one_of(_command, st.just("nan"), st.just("short")))


@settings(max_examples=60, deadline=None)
@given(st.lists(_event, min_size=1, max_size=12))
def test_output_never_jumps_never_exceeds_limits_and_always_stops(events):
    """Whatever arrives, whenever: |out| <= v_max, |d out| <= a_max dt, and the arm is at rest
    at most timeout + max|out|/a_max + one period after the last accepted command."""
    wd = make_watchdog()
    t = 0
    outs = []
    last_accept = None
    for gap, cmd in events:
        for _ in range(gap):
            outs.append(wd.step(t).qdot)
            t += DT_NS
        if cmd == "nan":
            payload = np.full(7, np.nan)
        elif cmd == "short":
            payload = np.zeros(3)
        else:
            payload = np.array(cmd)
        if wd.offer(payload, t) == "":
            last_accept = t
    speed_at_timeout = None
    while True:
        s = wd.step(t)
        outs.append(s.qdot)
        if last_accept is not None and t - last_accept == int(TIMEOUT_S * 1e9):
            speed_at_timeout = float(np.max(np.abs(s.qdot) / limits.A_MAX))
        if s.mode == "stopped" and not s.fresh:
            break
        t += DT_NS
        assert len(outs) < 20_000
    assert_limits(outs)
    if last_accept is not None and speed_at_timeout is not None:
        assert (t - last_accept) / 1e9 <= TIMEOUT_S + speed_at_timeout + DT + 1e-9
