"""Robot bridge without a transport: the sim backend's contract, backend selection, config
checks and the bridge's control period (``RobotBridgeService.step``) driven with a fake clock.

The last section tests the controller service's cycle the same way (the bridge's upstream:
robot state in, qdot_perf out).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pytest

from services.controller.config import ControllerConfig
from services.controller.ik import PerformanceController, PerformanceControllerConfig
from services.controller.service import ControllerService, SkipKind
from services.controller.trajectories import CircleXY
from services.robot_bridge.backends import (
    BACKENDS,
    Backend,
    BackendError,
    BackendUnavailable,
    SimBackend,
    make_backend,
)
from services.robot_bridge.config import DEFAULT_Q0, RobotBridgeConfig
from services.robot_bridge.service import RobotBridgeService
from shared.config import ConfigError, load_config
from shared.robot import limits
from shared.robot.model import RobotModel
from shared.service import Inbound
from shared.wire import NEVER_COMMANDED_AGE_S, JointVelocityCommand, RobotState, decode, encode, make_header

Q0 = np.array(DEFAULT_Q0)
MS = 1_000_000  # ns
MODEL = RobotModel()


class FakeClock:
    """A monotonic clock in ns that only moves when told to."""

    def __init__(self, start_ns: int = 10**12) -> None:
        self.now = start_ns

    def __call__(self) -> int:
        return self.now

    def advance(self, ns: int) -> int:
        self.now += ns
        return self.now


def sim(clock: FakeClock, **kw) -> SimBackend:
    return SimBackend(Q0, 1e-3, clock=clock, **kw)


_SEQ = [1000]
#: The wall clock of the bridge under test (fixtures point it at the bridge's fake clock).
_WALL_NOW = [time.time_ns]


def safe_cmd(qdot, seq: int | None = None, source: str = "safety", stamp_ns: int | None = None, parts_ns: int = 0,
             state_ns: int | None = None):
    """A qdot_safe as the safety service sends it; ``state_ns`` defaults to "computed from a
    state of right now" (the tests' bridges have their wall clock at time.time_ns())."""
    if seq is None:
        _SEQ[0] += 1
        seq = _SEQ[0]
    return JointVelocityCommand(
        header=make_header(seq, stamp_ns=stamp_ns),
        qdot=np.asarray(qdot, dtype=float),
        source=source,
        status="ok" if source == "safety" else "",
        body_parts_stamp_ns=parts_ns,
        state_stamp_ns=_WALL_NOW[0]() - 2 * MS if state_ns is None else state_ns,
    )


# ---- SimBackend: the backend contract -------------------------------------------------------


def test_sim_backend_is_a_backend_at_rest_after_start():
    clock = FakeClock()
    b = sim(clock)
    assert isinstance(b, Backend) and b.name == "sim" and b.period_s == 1e-3 and b.n_joints == 7
    assert not b.running
    with pytest.raises(BackendError, match="not started"):
        b.read()
    with pytest.raises(BackendError, match="not started"):
        b.write(np.zeros(7))
    b.start()
    assert b.running
    q, dq = b.read()
    np.testing.assert_array_equal(q, Q0)
    np.testing.assert_array_equal(dq, np.zeros(7))
    q[0] = 99.0  # read returns copies
    assert b.read()[0][0] == Q0[0]
    b.start(Q0 + 0.1)  # restart elsewhere
    np.testing.assert_allclose(b.read()[0], Q0 + 0.1)


def test_sim_backend_integrates_in_clock_time_with_zero_order_hold():
    clock = FakeClock()
    b = sim(clock)
    b.start()
    cmd = np.array([0.01, -0.01, 0.0, 0.005, 0.0, 0.0, 0.01])  # one acceleration step
    b.write(cmd)
    clock.advance(MS // 2)
    np.testing.assert_array_equal(b.read()[0], Q0)  # less than one period: nothing yet
    clock.advance(MS // 2)
    q, dq = b.read()
    np.testing.assert_allclose(dq, cmd)
    np.testing.assert_allclose(q, Q0 + cmd * 1e-3)
    clock.advance(9 * MS)  # a late caller: the command holds for 9 more periods
    q, dq = b.read()
    np.testing.assert_allclose(q, Q0 + cmd * 10e-3)
    assert b.steps == 10 and b.violations == {}


def test_sim_backend_drops_clock_jumps_beyond_the_catch_up_limit():
    clock = FakeClock()
    b = sim(clock, max_catchup_s=0.02)
    b.start()
    b.write(np.full(7, 0.01))
    clock.advance(5_000 * MS)  # a suspended process
    q, _ = b.read()
    assert b.steps == 20 and b.dropped_s == pytest.approx(4.98)
    np.testing.assert_allclose(q, Q0 + 0.01 * 0.02)


@pytest.mark.parametrize("use_kernels", [True, False])
def test_sim_backend_counts_contract_violations_and_strict_mode_raises(use_kernels):
    clock = FakeClock()
    b = sim(clock)
    b.use_kernels = use_kernels
    b.start()
    b.write(np.full(7, 0.5))  # a jump from rest
    assert b.violations == {"velocity_discontinuity": 1}
    clock.advance(MS)
    _, dq = b.read()
    np.testing.assert_allclose(dq, 0.01)  # the arm itself never accelerates beyond a_max
    b.write(np.full(7, 10.0))
    assert b.violations["velocity_limit"] == 1

    strict = sim(FakeClock(), strict=True)
    strict.start()
    with pytest.raises(BackendError, match="velocity_discontinuity"):
        strict.write(np.full(7, 0.5))
    np.testing.assert_array_equal(strict.command, np.zeros(7))  # the bad command was not taken


@pytest.mark.parametrize("use_kernels", [True, False])
@pytest.mark.parametrize("bad", [np.full(7, np.nan), np.zeros(6), np.array([0, 0, 0, 0, 0, 0, np.inf])])
def test_sim_backend_refuses_garbage(bad, use_kernels):
    b = sim(FakeClock())
    b.use_kernels = use_kernels
    b.start()
    with pytest.raises(BackendError):
        b.write(bad)


def test_sim_backend_compiled_checks_count_what_the_numpy_checks_count():
    """Commands at, just inside and just beyond both limits (the 1e-9 relative slack and the
    1e-12 absolute one), on a manual clock: the same violations and the same arm, bit for bit."""
    rng = np.random.default_rng(5)
    backends = []
    for use_kernels in (True, False):
        b = sim(FakeClock())
        b.use_kernels = use_kernels
        b.start()
        backends.append(b)
    dv = limits.A_MAX * 1e-3
    prev = np.zeros(7)
    for k in range(3000):
        scale = 1.0 + rng.choice([-2e-9, 0.0, 5e-10, 2e-9, 1e-3])
        if k % 3 == 0:
            cmd = rng.choice([-1.0, 1.0], 7) * limits.V_MAX * scale
        else:
            cmd = prev + rng.choice([-1.0, 1.0], 7) * dv * scale
        for b in backends:
            b.clock.advance(MS)
            b.write(cmd)
        prev = cmd
    fast, ref = backends
    assert fast.violations == ref.violations
    assert fast.violations["velocity_limit"] > 100 and fast.violations["velocity_discontinuity"] > 100
    assert fast.read()[0].tobytes() == ref.read()[0].tobytes()


def test_sim_backend_start_outside_the_limits_fails():
    b = sim(FakeClock())
    with pytest.raises(BackendError, match="outside the joint limits"):
        b.start(np.array([3.0, 0, 0, -1.0, 0, 2.0, 0]))
    with pytest.raises(ValueError):
        SimBackend([0.0, float("nan")])


def test_sim_backend_stop_is_idempotent_and_brakes_a_moving_arm():
    clock = FakeClock()
    b = sim(clock)
    b.start()
    b.stop()
    b.stop()
    assert not b.running and b.stopped_while_moving == 0
    b.start()
    for _ in range(50):  # ramp to 0.5 rad/s properly
        b.write(b.command + 0.01)
        clock.advance(MS)
        b.read()
    assert b.violations == {}
    arm = b.arm
    b.stop()  # a caller that did not ramp down: the backend brakes by itself
    assert b.stopped_while_moving == 1 and not np.any(arm.dq)


# ---- make_backend -----------------------------------------------------------------------------


def test_make_backend_sim_uses_the_config():
    cfg = RobotBridgeConfig(q0=[0.1, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785], control_hz=500.0)
    b = make_backend("sim", cfg)
    assert isinstance(b, SimBackend) and b.period_s == pytest.approx(2e-3)
    b.start()
    assert b.read()[0][0] == pytest.approx(0.1)
    b.stop()


def test_make_backend_unknown_name_names_the_option():
    with pytest.raises(ValueError) as info:
        make_backend("franka", RobotBridgeConfig())
    text = str(info.value)
    assert "'franka'" in text and "'backend'" in text and "'sim'" in text and "'franky'" in text
    assert "'pylibfranka'" in text and "fr3" not in BACKENDS


# ---- RobotBridgeConfig -------------------------------------------------------------------------


def test_config_defaults():
    cfg = load_config(RobotBridgeConfig, env={})
    assert cfg.backend == "sim" and cfg.q0 == list(DEFAULT_Q0)
    assert cfg.control_hz == 1000.0 and cfg.rate_hz == 1000.0
    assert cfg.state_hz == 250.0 and cfg.state_every == 4 and cfg.watchdog_s == 0.05


@pytest.mark.parametrize(
    "override, field",
    [
        ("backend=franka", "backend"),
        ("q0=[0, 0, 0]", "q0"),
        ("q0=[0, 0, 0, -2.2, 0, 2.0, .nan]", "q0"),
        ("q0=[3.0, -0.3, 0, -2.2, 0, 2.0, 0.785]", "q0"),  # J1 beyond 2.7437
        ("q0=[0, -0.3, 0, 0.0, 0, 2.0, 0.785]", "q0"),  # J4 must be < -0.1518
        ("control_hz=0", "control_hz"),
        ("control_hz=1e6", "control_hz"),
        ("state_hz=0", "state_hz"),
        ("state_hz=2000", "state_hz"),
        ("state_hz=300", "state_hz"),  # 1000 / 300 is not whole
        ("watchdog_s=0", "watchdog_s"),
        ("watchdog_s=0.001", "watchdog_s"),  # shorter than two control periods
        ("watchdog_s=5", "watchdog_s"),
        ("watchdog_s=abc", "watchdog_s"),
    ],
)
def test_config_errors_name_the_field(override, field):
    with pytest.raises(ConfigError) as info:
        load_config(RobotBridgeConfig, overrides=[override], env={})
    assert info.value.field == field
    assert field in str(info.value)


@pytest.mark.parametrize("backend", ["franky", "pylibfranka"])
def test_config_real_backends_need_1khz_and_an_address(backend):
    with pytest.raises(ConfigError) as info:
        load_config(RobotBridgeConfig, overrides=[f"backend={backend}", "control_hz=500", "robot_ip=10.0.0.2"], env={})
    assert info.value.field == "control_hz"
    with pytest.raises(ConfigError) as info:
        load_config(RobotBridgeConfig, overrides=[f"backend={backend}"], env={})
    assert info.value.field == "robot_ip" and "robot_ip" in str(info.value)
    load_config(RobotBridgeConfig, overrides=[f"backend={backend}", "fake_robot=true"], env={})


@pytest.mark.parametrize(
    "override, field",
    [
        ("max_acceleration=10.5", "max_acceleration"),
        ("max_jerk=6000", "max_jerk"),
        ("velocity_scale=1.2", "velocity_scale"),
        ("relative_dynamics_factor=1.0", "relative_dynamics_factor"),  # looser than 9.9 / 10
        ("realtime=sometimes", "realtime"),
        ("max_state_age_s=0", "max_state_age_s"),
        ("collision.upper_torque=[1, 2]", "collision"),
    ],
)
def test_config_limits_above_the_fr3_and_bad_vendor_settings_name_the_field(override, field):
    with pytest.raises(ConfigError) as info:
        load_config(RobotBridgeConfig, overrides=[override], env={})
    assert info.value.field == field


def test_config_state_every():
    cfg = load_config(RobotBridgeConfig, overrides=["control_hz=500", "state_hz=100"], env={})
    assert cfg.state_every == 5


# ---- the bridge's control period, without Zenoh ------------------------------------------------


@pytest.fixture
def bridge():
    clock = FakeClock()
    service = RobotBridgeService(RobotBridgeConfig(), backend=sim(clock), model=MODEL)
    service.clock = clock  # for the tests
    service.wall_offset_ns = time.time_ns() - clock.now
    _WALL_NOW[0] = lambda: service.wall_ns(clock.now)
    service.gate.token_changed(True)  # one safety service alive
    service.start_robot()
    yield service
    _WALL_NOW[0] = time.time_ns


def periods(service, n: int, command: Inbound | None = None, refresh: bool = False):
    """Run ``n`` periods of 1 ms; returns the states published."""
    clock = service.clock
    states = []
    for k in range(n):
        cmd = command
        if refresh and command is not None:  # a new message every period, from a fresh state
            m = command.message
            cmd = Inbound(safe_cmd(m.qdot, stamp_ns=m.header.stamp_ns, parts_ns=m.body_parts_stamp_ns,
                                   state_ns=service.wall_ns(clock.now) - 5 * MS), clock.now)
        elif k > 0:
            cmd = None
        state = service.step(clock.now, cmd)
        if state is not None:
            states.append(state)
        clock.advance(MS)
    return states


def test_bridge_publishes_state_at_state_hz_and_it_is_valid_on_the_wire(bridge):
    states = periods(bridge, 100)
    assert len(states) == 25  # 250 Hz of 1 kHz
    s = states[0]
    assert isinstance(decode(encode(s), RobotState), RobotState)
    np.testing.assert_array_equal(s.q, Q0)
    np.testing.assert_allclose(s.ee_position, MODEL.compute(Q0).ee_position)
    assert s.mode == "stopped" and s.backend == "sim"
    assert s.command_age_s == NEVER_COMMANDED_AGE_S and math.isfinite(s.command_age_s)
    assert s.last_command_stamp_ns == 0 and s.last_body_parts_stamp_ns == 0
    assert [st.header.seq for st in states] == list(range(25))


def test_bridge_rejects_a_command_delivered_late(bridge):
    """A qdot_safe stamped long before it arrives (queued during an outage) never moves the arm."""
    late = safe_cmd(np.full(7, 0.3), stamp_ns=time.time_ns() - int(1e9))
    assert not bridge.offer(late, bridge.clock.now)
    assert bridge.bad.count("qdot_safe") == 1
    future = safe_cmd(np.full(7, 0.3), stamp_ns=time.time_ns() + int(1e9))
    assert not bridge.offer(future, bridge.clock.now)
    fresh = safe_cmd(np.full(7, 0.3), stamp_ns=time.time_ns())
    assert bridge.offer(fresh, bridge.clock.now)


def test_bridge_follows_qdot_safe_within_the_limits_and_copies_the_stamps(bridge):
    qdot = np.array([0.5, 0.0, -0.2, 0.0, 0.0, 0.0, 0.3])
    stamp = time.time_ns()
    msg = safe_cmd(qdot, seq=7, stamp_ns=stamp, parts_ns=stamp - 17_000_000)
    states = periods(bridge, 200, Inbound(msg, bridge.clock.now), refresh=True)
    last = states[-1]
    assert last.mode == "moving"
    np.testing.assert_allclose(last.dq, qdot)
    assert last.q[0] > Q0[0] + 0.05 and last.q[2] < Q0[2]
    assert last.last_command_stamp_ns == msg.header.stamp_ns and last.fault == "" and not last.stale
    assert last.last_body_parts_stamp_ns == msg.body_parts_stamp_ns
    assert last.command_age_s < 0.002
    np.testing.assert_allclose(last.ee_position, MODEL.compute(last.q).ee_position)
    dqs = [np.zeros(7)] + [s.dq for s in states]
    for a, b in zip(dqs, dqs[1:]):  # 4 periods between states: at most 0.04 rad/s change
        assert np.all(np.abs(b - a) <= 4 * 0.01 + 1e-9)
    assert bridge.backend.violations == {}


def test_bridge_stops_by_itself_when_qdot_safe_goes_stale(bridge):
    qdot = np.array([1.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0])
    periods(bridge, 150, Inbound(safe_cmd(qdot), bridge.clock.now), refresh=True)
    t_last = bridge.clock.now - MS  # the last command arrived one period ago
    states = periods(bridge, 400)
    stopped = next(s for s in states if s.mode == "stopped" and not np.any(s.dq))
    # decelerating from max |dq| = 1 rad/s at 10 rad/s^2 takes 0.1 s, after the 50 ms timeout
    rest_s = stopped.command_age_s
    # the fastest jerk-limited stop from 1 rad/s at 9.9 rad/s^2, 4950 rad/s^3 takes 0.103 s
    assert rest_s <= 0.05 + 1.0 / 9.9 + 9.9 / 4950 + 2 * 0.004 + 1e-9  # + state period + arm lag
    modes = [s.mode for s in states]
    assert modes[0] == "moving" and "stopping" in modes and modes[-1] == "stopped"
    assert states[-1].command_age_s == pytest.approx((bridge.clock.now - t_last) / 1e9, abs=0.005)
    assert bridge.backend.violations == {}


def test_a_held_command_is_used_up_to_the_watchdog_and_never_after(bridge):
    """Missed control deadline, period by period: the shaping stage holds the last command
    (without a ruckig call) while it is fresh (at most ``watchdog_s`` since arrival and its
    state at most ``max_state_age_s`` old), and from the first period past that it brakes: no
    later period repeats the command, every moving joint slows down monotonically to rest."""
    qdot = np.array([0.4, 0.0, -0.3, 0.0, 0.5, 0.0, 0.2])
    periods(bridge, 150, Inbound(safe_cmd(qdot), bridge.clock.now), refresh=True)
    t_last = bridge.clock.now - MS  # arrival of the last command
    assert np.array_equal(bridge.shaper.velocity, qdot)  # reached and held
    holds = bridge.shaper.holds
    # ``periods(refresh=True)`` computes each command from a state 5 ms old: the state-age rule
    # expires first here (50 - 5 ms after arrival), the arrival rule at 50 ms.
    fresh_ns = min(int(round(bridge.config.watchdog_s * 1e9)), int(round(bridge.config.max_state_age_s * 1e9)) - 5 * MS)
    speeds = []
    for _ in range(200):
        bridge.step(bridge.clock.now)
        age = bridge.clock.now - t_last
        v = bridge.shaper.velocity.copy()
        if age <= fresh_ns:
            assert np.array_equal(v, qdot), f"command not held at age {age / 1e6} ms"
        else:
            assert not np.array_equal(v, qdot), f"command repeated past the watchdog at {age / 1e6} ms"
            speeds.append(np.abs(v))
        bridge.clock.advance(MS)
    assert bridge.shaper.holds > holds  # the held periods did not call ruckig
    speeds = np.array(speeds)
    moving = qdot != 0
    assert np.all(speeds[0, moving] < np.abs(qdot[moving]))  # braking from the first period past it
    assert np.all(np.diff(speeds[:, moving], axis=0) <= 0)  # monotone, no re-acceleration
    assert not np.any(speeds[-1]) and bridge.shaper.at_rest and bridge.mode == "stopped"


def test_bridge_ignores_commands_from_other_sources_and_bad_shapes(bridge, caplog):
    caplog.set_level(logging.WARNING, logger="hcbf")
    now = bridge.clock.now
    assert not bridge.offer(safe_cmd(np.full(7, 0.5), source="controller"), now)
    assert not bridge.offer(safe_cmd(np.full(3, 0.5)), now)
    nan = safe_cmd(np.full(7, 0.5))
    nan.qdot[0] = np.nan  # cannot come off the wire (decode rejects it), but never trust it
    assert not bridge.offer(nan, now)
    assert bridge.bad.counts["qdot_safe"] == 3
    assert bridge.mode == "stopped"
    assert "qdot_safe from a non-safety source" in caplog.text
    states = periods(bridge, 100)
    assert all(not np.any(s.dq) and s.mode == "stopped" for s in states)
    np.testing.assert_array_equal(states[-1].q, Q0)
    assert states[-1].command_age_s == NEVER_COMMANDED_AGE_S


def test_bridge_latches_a_backend_fault_until_an_operator_recovers():
    class Flaky(SimBackend):
        fail = False
        recovered = 0

        def read(self):
            if self.fail:
                raise BackendError("communication_constraints_violation")
            return super().read()

        def recover(self):
            self.recovered += 1

    clock = FakeClock()
    backend = Flaky(Q0, 1e-3, clock=clock)
    service = RobotBridgeService(RobotBridgeConfig(state_hz=1000.0), backend=backend, model=MODEL)
    service.clock = clock
    service.wall_offset_ns = time.time_ns() - clock.now
    _WALL_NOW[0] = lambda: service.wall_ns(clock.now)
    service.gate.token_changed(True)
    service.start_robot()
    cmd = Inbound(safe_cmd(np.full(7, 0.1)), clock.now)
    periods(service, 20, cmd, refresh=True)
    backend.fail = True
    states = periods(service, 3)
    assert all(s.mode == "fault" and s.stale and "communication_constraints_violation" in s.fault for s in states)
    assert service.faults == 1
    backend.fail = False
    # the backend reads again, commands keep coming: the fault stays latched, nothing moves
    states = periods(service, 30, cmd, refresh=True)
    assert all(s.mode == "fault" for s in states) and backend.recovered == 0
    # a recover request in mode fault clears it; the arm waits for a new command
    service.request_recover("operator checked the arm")
    state = periods(service, 1)[0]
    assert state.mode == "stopped" and state.fault == "" and not state.stale and backend.recovered == 1
    periods(service, 20, cmd, refresh=True)
    assert service.mode == "moving"
    # a recover request outside mode fault does nothing
    service.request_recover("again")
    periods(service, 1)
    assert backend.recovered == 1 and service.mode == "moving"


def test_interleaved_sequences_latch_a_fault_and_brake(bridge):
    assert bridge.offer(safe_cmd(np.full(7, 0.2), seq=100), bridge.clock.now)
    periods(bridge, 30, Inbound(safe_cmd(np.full(7, 0.2), seq=101), bridge.clock.now))
    assert not bridge.offer(safe_cmd(np.full(7, 0.2), seq=5), bridge.clock.now)  # a second publisher
    states = periods(bridge, 200)
    assert all(s.mode == "fault" and "second publisher" in s.fault for s in states)
    assert not np.any(states[-1].dq) and bridge.backend.violations == {}
    # a safety restart (token gone and back) may restart its sequence: allowed after recovery
    bridge.gate.token_changed(False)
    bridge.gate.token_changed(True)
    bridge.request_recover("restarted safety")
    periods(bridge, 1)
    assert bridge.mode == "stopped"
    assert bridge.offer(safe_cmd(np.full(7, 0.2), seq=0), bridge.clock.now)


def test_commands_need_exactly_one_safety_token(bridge):
    bridge.gate.token_changed(False)
    assert not bridge.offer(safe_cmd(np.full(7, 0.2)), bridge.clock.now)
    bridge.gate.token_changed(True)
    bridge.gate.token_changed(True)
    assert not bridge.offer(safe_cmd(np.full(7, 0.2)), bridge.clock.now)
    bridge.gate.token_changed(False)
    assert bridge.offer(safe_cmd(np.full(7, 0.2)), bridge.clock.now)
    assert bridge.gate.rejected["token"] == 2


def test_a_command_from_an_old_state_is_not_applied(bridge):
    """Age at the point of use, on the bridge's own clock: 60 ms old state -> brake."""
    old = safe_cmd(np.full(7, 0.3), state_ns=bridge.wall_ns(bridge.clock.now) - 60 * MS)
    states = periods(bridge, 40, Inbound(old, bridge.clock.now))
    assert all(not np.any(s.dq) and s.mode == "stopped" for s in states)
    assert bridge.watchdog.state_too_old > 0
    # a future state stamp cannot be ours: rejected outright
    assert not bridge.offer(safe_cmd(np.full(7, 0.3), state_ns=bridge.wall_ns(bridge.clock.now) + 10**9), bridge.clock.now)


def test_clock_offset_is_measured_and_published(bridge):
    now = bridge.clock.now
    wall = bridge.wall_ns(now)
    # safety clock 30 ms ahead; state stamped 4 ms before the command arrives
    m = safe_cmd(np.zeros(7), stamp_ns=wall + 30 * MS - 2 * MS, state_ns=wall - 4 * MS)
    assert bridge.offer(m, now)
    state = bridge.state(now)
    assert state.clock_offset_s == pytest.approx(0.030, abs=0.0025)


def test_bridge_teardown_ramps_down_before_stopping_the_backend():
    # Real clock: teardown paces its ramp in wall time.
    backend = SimBackend(Q0, 1e-3)
    service = RobotBridgeService(RobotBridgeConfig(), backend=backend, model=MODEL)
    service.gate.token_changed(True)
    service.start_robot()
    qdot = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    deadline = time.monotonic() + 2.0
    while not np.allclose(service.dq, qdot) and time.monotonic() < deadline:
        now = time.monotonic_ns()
        service.step(now, Inbound(safe_cmd(qdot), now))
        time.sleep(0.0005)
    assert np.allclose(service.dq, qdot)
    arm = backend.arm
    t0 = time.monotonic()
    service.teardown()
    elapsed = time.monotonic() - t0
    assert not backend.running
    assert backend.stopped_while_moving == 0  # the bridge brought it to rest itself
    assert not np.any(arm.dq) and backend.violations == {}
    assert 0.09 <= elapsed < 1.0  # 1 rad/s at 9.9 rad/s^2 = 0.1 s of ramp
    assert service.mode == "stopped"
    service.teardown()  # idempotent


def test_bridge_main_reports_an_unavailable_backend(capsys):
    rc = RobotBridgeService.main(["--set", "backend=fr3", "--set", "bus.connect=[tcp/127.0.0.1:9]"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "backend" in err and "'franky'" in err and "'pylibfranka'" in err


def test_bridge_main_rejects_a_bad_config(capsys):
    assert RobotBridgeService.main(["--set", "watchdog_s=-1"]) == 2
    assert "watchdog_s" in capsys.readouterr().err


# ---- the controller's cycle, without Zenoh -------------------------------------------------------


def robot_state(q=Q0, seq: int = 3) -> RobotState:
    return RobotState(header=make_header(seq), q=np.asarray(q, dtype=float), dq=np.zeros(7),
                      ee_position=MODEL.compute(q).ee_position, mode="stopped")


def test_controller_config_defaults_and_errors_name_the_field():
    cfg = load_config(ControllerConfig, env={})
    assert cfg.rate_hz == 100.0 and cfg.state_timeout_s == 0.1
    assert cfg.trajectory_config() == {"type": "circle_xy", "center": [0.45, 0.0, 0.45], "radius": 0.1, "period": 8.0}
    assert load_config(ControllerConfig, overrides=["trajectory.radius=0.15"], env={}).trajectory_config()["radius"] == 0.15
    for override, field in [
        ("trajectory.radius=-1", "trajectory"),
        ("trajectory={type: spiral}", "trajectory"),
        ("trajectory={type: square, radius: 1}", "trajectory"),
        ("gain=0", "gain"),
        ("damping=-1", "damping"),
        ("null_space_gain=[1, 2]", "null_space_gain"),
        ("null_space_gain=-1", "null_space_gain"),
        ("rate_hz=0", "rate_hz"),
        ("state_timeout_s=0", "state_timeout_s"),
    ]:
        with pytest.raises(ConfigError) as info:
            load_config(ControllerConfig, overrides=[override], env={})
        assert info.value.field == field, (override, info.value)
        assert field in str(info.value)


def test_controller_publishes_nothing_without_a_fresh_state_and_logs_once(caplog):
    caplog.set_level(logging.WARNING, logger="hcbf")
    svc = ControllerService(load_config(ControllerConfig, env={}), model=MODEL)
    now = 5 * 10**12
    assert svc.cycle(now, None) is None
    assert svc.cycle(now + 10 * MS, None) is None
    assert caplog.text.count("no robot state") == 1 and svc.waiting.kind is SkipKind.NO_STATE
    stale = Inbound(robot_state(), now)
    assert svc.cycle(now + 101 * MS, stale) is None
    assert svc.waiting.kind is SkipKind.STALE_STATE
    assert "controller: not publishing qdot_perf: robot state is stale (older than 0.1 s)" in caplog.text
    assert svc.published == 0 and svc.skipped == 3


def test_controller_cycle_follows_the_trajectory():
    cfg = load_config(ControllerConfig, env={})
    svc = ControllerService(cfg, model=MODEL)
    traj = CircleXY()
    reference = PerformanceController(MODEL, PerformanceControllerConfig())
    t0 = 7 * 10**12
    state = robot_state()
    for k in range(5):
        now = t0 + k * 250 * MS
        cmd = svc.cycle(now, Inbound(state, now - MS))
        assert cmd is not None and cmd.source == "controller" and cmd.status == ""
        p, pdot = traj.sample(k * 0.25)
        np.testing.assert_allclose(cmd.p_des, p)
        np.testing.assert_allclose(cmd.pdot_des, pdot)
        np.testing.assert_allclose(cmd.qdot, reference.qdot_perf(state.q, p, pdot))
        assert cmd.state_stamp_ns == state.header.stamp_ns and cmd.header.seq == k
        decode(encode(cmd), JointVelocityCommand)
    assert svc.published == 5


def test_instance_tokens_count_per_key_and_a_new_instance_starts_an_epoch():
    """Per-session safety tokens (alive/safety/<zid>): a key is alive or not; two keys = two
    safety services (reject); the survivor of two is a new instance, so its sequence may restart."""
    from services.robot_bridge.gate import CommandGate, GateRejectKind

    gate = CommandGate(max_command_delay_s=0)
    a, b = "hcbf/c/alive/safety/aa", "hcbf/c/alive/safety/bb"
    gate.token_changed(True, a)
    gate.token_changed(True, a)  # a repeated report is the same token
    assert gate.tokens == 1
    assert gate.admit("safety", 10, 1, 0, 1) is None
    gate.token_changed(True, b)
    why = gate.admit("safety", 11, 1, 0, 1)
    assert why.kind is GateRejectKind.TOKEN and "2 safety" in why.detail
    gate.token_changed(False, a)
    assert gate.tokens == 1
    assert gate.admit("safety", 0, 1, 0, 1) is None, "b is a new instance: its numbering may restart"
    assert gate.admit("safety", 0, 1, 0, 1).kind is GateRejectKind.INTERLEAVED
    gate.token_changed(False, b)
    gate.token_changed(False, b)
    assert gate.tokens == 0 and gate.admit("safety", 1, 1, 0, 1).kind is GateRejectKind.TOKEN


def test_watchdog_rejections_carry_their_kind_and_the_text_they_always_had(monkeypatch):
    """The watchdog counts a rejection by its kind (the same counter keys as ever), never by
    reading the text."""
    from services.robot_bridge import watchdog as wd
    from services.robot_bridge.watchdog import Watchdog, WatchdogRejectKind, check_command
    from shared.reason import Reason

    assert check_command([0.0, float("nan")], 2) == (
        None, Reason(WatchdogRejectKind.NON_FINITE, "non-finite joint velocity [0.0, nan]"))
    assert check_command([0.0] * 6, 7) == (
        None, Reason(WatchdogRejectKind.SHAPE, "expected 7 joint velocities, got shape (6,)"))
    assert check_command("abc", 7) == (None, Reason(WatchdogRejectKind.SHAPE, "not a vector of numbers: 'abc'"))
    w = Watchdog(7)
    assert w.offer(np.full(7, np.inf), 0).kind is WatchdogRejectKind.NON_FINITE
    assert w.offer(np.zeros(3), 0).kind is WatchdogRejectKind.SHAPE
    # whatever the detail says, the kind decides
    monkeypatch.setattr(wd, "check_command", lambda qdot, n: (None, Reason(WatchdogRejectKind.NON_FINITE, "shape?")))
    assert w.offer(np.zeros(7), 0) == Reason(WatchdogRejectKind.NON_FINITE, "shape?")
    w.halt()
    assert str(w.offer(np.zeros(7), 0)) == "the bridge is stopping; commands are ignored"
    assert w.rejected == {"non_finite": 2, "shape": 1, "halted": 1} and w.accepted == 0


def test_gate_rejections_carry_their_kind_and_the_text_they_always_had():
    from services.robot_bridge.gate import CommandGate, GateRejectKind

    gate = CommandGate(max_command_delay_s=0.25)
    gate.token_changed(True)
    wall = 10**18
    source = gate.admit("controller", 1, wall, 0, wall)
    assert (source.kind, str(source)) == (GateRejectKind.SOURCE, "qdot_safe from a non-safety source ('controller')")
    late = gate.admit("safety", 1, wall - 500_000_000, 0, wall)
    assert (late.kind, str(late)) == (GateRejectKind.LATE, "qdot_safe 0.500 s old on arrival by the wall clocks (> 0.25 s)")
    future = gate.admit("safety", 1, wall + 500_000_000, 0, wall)
    assert future.kind is GateRejectKind.FUTURE and str(future).startswith("qdot_safe stamped 0.500 s in the future")
    ahead = gate.admit("safety", 1, wall, wall + 2 * 10**9, wall)
    assert (ahead.kind, str(ahead)) == (GateRejectKind.FUTURE_STATE, "state_stamp_ns lies 2.000 s in this bridge's future")
    assert gate.admit("safety", 1, wall, 0, wall) is None
    assert gate.rejected == {"source": 1, "late": 1, "future": 1, "future_state": 1}


@pytest.mark.parametrize("kind, latched", [("interleaved", True), ("late", False), ("token", False)])
def test_the_bridge_latches_a_fault_on_the_interleaved_kind_only(bridge, kind, latched):
    """The fault follows the rejection's kind; the text (here the same for all) is only reported."""
    from services.robot_bridge.gate import GateRejectKind
    from shared.reason import Reason

    why = Reason(GateRejectKind(kind), "a second publisher (or a replay) on qdot_safe")
    bridge.gate.admit = lambda *args: why
    assert not bridge.offer(safe_cmd(np.full(7, 0.2)), bridge.clock.now)
    state = periods(bridge, 1)[0]
    assert (state.mode == "fault") == latched
    assert state.fault == (str(why) if latched else "")


def test_commands_in_mode_fault_are_counted_as_fault(bridge):
    bridge.mode = "fault"
    assert not bridge.offer(safe_cmd(np.full(7, 0.2)), bridge.clock.now)
    assert bridge.watchdog.rejected == {"fault": 1}
