"""The safety service's cycle logic and staleness policy, without a transport."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from services.safety.config import SafetyServiceConfig
from services.safety.service import SafetyService
from services.safety.staleness import StalenessConfig, assess
from shared.config import ConfigError, load_config
from shared.robot.model import RobotModel
from shared.service import Inbound
from shared.wire import BodyParts, JointVelocityCommand, RobotState, StopKind, encode, make_header

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
MODEL = RobotModel()
EE = MODEL.compute(Q0).ee_position


def _state(wall_ns: int, q=Q0) -> RobotState:
    return RobotState(header=make_header(1, stamp_ns=wall_ns), q=q.copy(), dq=np.zeros(7),
                      ee_position=MODEL.compute(q).ee_position, mode="moving")


def _parts(wall_ns: int, positions, velocities=None, radii=None, priorities=None, names=None, ages=None) -> BodyParts:
    positions = np.atleast_2d(np.asarray(positions, dtype=float))
    k = len(positions)
    return BodyParts(
        header=make_header(1, stamp_ns=wall_ns),
        names=names or [f"part{i}" for i in range(k)],
        track_ids=np.zeros(k, dtype=np.int64),
        positions=positions,
        velocities=np.zeros((k, 3)) if velocities is None else np.asarray(velocities, dtype=float),
        radii=np.full(k, 0.1) if radii is None else np.asarray(radii, dtype=float),
        priorities=np.zeros(k, dtype=np.int64) if priorities is None else np.asarray(priorities),
        ages_s=np.zeros(k) if ages is None else np.asarray(ages, dtype=float),
        confidences=np.ones(k),
    )


def _perf(wall_ns: int, qdot) -> JointVelocityCommand:
    return JointVelocityCommand(header=make_header(5, stamp_ns=wall_ns), qdot=np.asarray(qdot, dtype=float),
                                source="controller")


@pytest.fixture()
def service() -> SafetyService:
    # A 50 ms acceleration window: these tests are about the filter and the staleness policy;
    # the default window (one safety period) has its own test below.
    return SafetyService(SafetyServiceConfig(accel_horizon_s=0.05))


def _run(service, state=None, parts=None, perf=None, age_s=0.0):
    mono, wall = time.monotonic_ns(), time.time_ns()
    recv = mono - int(age_s * 1e9)
    wrap = lambda m: None if m is None else Inbound(m, recv)  # noqa: E731
    return service.cycle(mono, wall, wrap(state), wrap(parts), wrap(perf))


def test_far_person_passes_the_performance_command(service):
    now = time.time_ns()
    qdot = np.full(7, 0.05)
    cmd, status = _run(service, _state(now), _parts(now, [[2.0, 2.0, 1.0]]), _perf(now, qdot))
    assert cmd.source == "safety" and cmd.status == "ok"
    np.testing.assert_allclose(cmd.qdot, qdot)
    assert cmd.body_parts_stamp_ns == now and cmd.perf_seq == 5
    encode(cmd), encode(status)  # valid on the wire


def test_head_in_the_way_changes_the_command(service):
    now = time.time_ns()
    kin = MODEL.compute(Q0)
    J = kin.ee_jacobian
    qdot = np.linalg.pinv(J) @ np.array([0.3, 0.0, 0.0])  # drive the end effector into +x
    head = EE + np.array([0.2, 0.0, 0.0])
    cmd, status = _run(service, _state(now), _parts(now, [head], velocities=[[-0.2, 0, 0]], names=["head"]),
                       _perf(now, qdot))
    # fr3_hand geometry (the service default): the head 0.2 m ahead with the 8 ms margin is
    # already close to the hand capsule, so the strict row may need the best-effort stage.
    assert cmd.status in ("ok", "relaxed", "infeasible")
    assert not np.allclose(cmd.qdot, qdot)
    assert (J @ cmd.qdot)[0] < (J @ qdot)[0]
    assert "head" in status.min_h


@pytest.mark.parametrize(
    "inputs, kind, text",
    [
        (dict(state=False), StopKind.ROBOT_STATE_MISSING, "robot state missing"),
        (dict(parts=False), StopKind.NO_BODY_PARTS, "no body parts received yet"),
    ],
)
def test_missing_inputs_stop(service, inputs, kind, text):
    now = time.time_ns()
    state = None if inputs.get("state") is False else _state(now)
    parts = None if inputs.get("parts") is False else _parts(now, [[2, 2, 1]])
    cmd, status = _run(service, state, parts, _perf(now, np.full(7, 0.3)))
    assert cmd.status == "stop" and np.all(cmd.qdot == 0)
    assert service.last_stop.kind is kind and status.stop_reason == text


def test_stale_robot_state_stops(service):
    now = time.time_ns()
    old = now - int(0.2e9)
    cmd, status = _run(service, _state(old), _parts(now, [[2, 2, 1]]), _perf(now, np.full(7, 0.3)))
    assert cmd.status == "stop" and service.last_stop.kind is StopKind.ROBOT_STATE_STALE
    assert re.fullmatch(r"robot state stale \(0\.2\d\d s\)", status.stop_reason), status.stop_reason


def test_stale_qdot_perf_is_zero_task_velocity(service):
    now = time.time_ns()
    cmd, status = _run(service, _state(now), _parts(now, [[2, 2, 1]]), _perf(now - int(1e9), np.full(7, 0.3)))
    assert cmd.status == "ok"
    np.testing.assert_allclose(cmd.qdot, 0.0)
    assert status.stale["qdot_perf"] and cmd.perf_seq == -1


def test_stale_body_parts_inflate_then_stop(service):
    cfg = StalenessConfig()
    names = ["head", "left_hand"]
    lat = cfg.command_latency_s
    soft = assess(cfg, 0.0, 0.0, 0.2, np.array([0.0, 0.05]), names, True)
    assert soft.stop_reason is None and soft.stale["body_parts"]
    np.testing.assert_allclose(soft.reaction_s, [0.2 + lat, 0.25 + lat])
    fresh = assess(cfg, 0.0, 0.0, 0.01, np.zeros(2), names, True)
    np.testing.assert_allclose(fresh.reaction_s, 0.01 + lat)
    assert not fresh.stale["body_parts"]
    # Continuous in the age: no step anywhere below the hard limit.
    ages = np.linspace(0.0, 0.49, 200)
    t = [assess(cfg, 0.0, 0.0, a, np.zeros(2), names, True).reaction_s[0] for a in ages]
    assert np.all(np.diff(t) > 0) and np.max(np.diff(t)) < 2 * (ages[1] - ages[0])
    hard = assess(cfg, 0.0, 0.0, 0.6, np.zeros(2), names, True)
    assert hard.stop_reason.kind is StopKind.BODY_PARTS_STALE and str(hard.stop_reason) == "body parts stale (0.600 s)"
    # A part predicted (not seen) for long enough also triggers the stop.
    predicted = assess(cfg, 0.0, 0.0, 0.01, np.array([0.0, 0.7]), names, True)
    assert predicted.stop_reason.kind is StopKind.BODY_PARTS_STALE and str(predicted.stop_reason) == "body parts stale (0.710 s)"


def test_staleness_stops_carry_their_kind_and_the_text_they_always_had():
    cfg = StalenessConfig()
    missing = assess(cfg, float("inf"), 0.0, 0.0, np.zeros(0), [], True).stop_reason
    old = assess(cfg, 0.0612, 0.0, 0.0, np.zeros(0), [], True).stop_reason
    no_parts = assess(cfg, 0.0, 0.0, float("inf"), np.zeros(0), [], False).stop_reason
    assert (missing.kind, str(missing)) == (StopKind.ROBOT_STATE_MISSING, "robot state missing")
    assert (old.kind, str(old)) == (StopKind.ROBOT_STATE_STALE, "robot state stale (0.061 s)")
    assert (no_parts.kind, str(no_parts)) == (StopKind.NO_BODY_PARTS, "no body parts received yet")
    assert assess(StalenessConfig(require_body_parts=False), 0.0, 0.0, float("inf"), np.zeros(0), [], False).stop_reason is None


def test_stale_parts_command_through_the_service(service):
    now = time.time_ns()
    head = EE + np.array([0.35, 0.0, 0.0])
    # 0.2 s old: inflated by 0.32 m, so the head now overlaps the robot and the command changes.
    fresh, _ = _run(service, _state(now), _parts(now, [head], names=["head"]), _perf(now, np.zeros(7)))
    old, _ = _run(service, _state(now), _parts(now - int(0.2e9), [head], names=["head"]), _perf(now, np.zeros(7)))
    assert fresh.status == "ok" and np.allclose(fresh.qdot, 0)
    assert old.status != "stop" and not np.allclose(old.qdot, 0)
    very_old, st = _run(service, _state(now), _parts(now - int(0.6e9), [head], names=["head"]), _perf(now, np.zeros(7)))
    assert very_old.status == "stop" and service.last_stop.kind is StopKind.BODY_PARTS_STALE
    assert st.stop_reason.startswith("body parts stale (")


def test_filter_failure_is_a_stop_not_a_crash(service):
    now = time.time_ns()
    bad_q = RobotState(header=make_header(1, stamp_ns=now), q=np.zeros(6), dq=np.zeros(6),
                       ee_position=np.zeros(3), mode="moving")
    cmd, status = _run(service, bad_q, _parts(now, [[2, 2, 1]]), _perf(now, np.zeros(7)))
    assert cmd.status == "stop" and service.last_stop.kind is StopKind.FILTER_ERROR
    assert status.stop_reason == "filter error: ValueError: expected 7 joints, got q (6,), qdot_perf (7,)"
    assert np.all(np.isfinite(cmd.qdot))


def test_a_run_of_stops_is_logged_once_per_kind_whatever_its_detail(service, caplog):
    """The age in "robot state stale (0.2.. s)" changes every cycle: one warning per run of
    one kind, a new one when the kind changes, and the resume names the kind."""
    now = time.time_ns()
    parts, perf = _parts(now, [[2, 2, 1]]), _perf(now, np.zeros(7))
    with caplog.at_level("INFO", logger="hcbf"):
        for age in (0.2, 0.3, 0.4):
            _run(service, _state(now - int(age * 1e9)), parts, perf)
        _run(service, None, parts, perf)
        _run(service, _state(now), parts, perf)
    lines = [r.getMessage() for r in caplog.records if r.name == "hcbf"]
    assert len([m for m in lines if m.startswith("safety: controlled stop: robot state stale (")]) == 1
    assert "safety: controlled stop: robot state missing" in lines
    assert lines[-1] == "safety: resuming after stop (robot state missing)"


def test_config_validation_names_the_field():
    with pytest.raises(ConfigError) as err:
        load_config(SafetyServiceConfig, overrides=["filter.beta={0: 5}"], env={})
    assert "filter" in err.value.field
    with pytest.raises(ConfigError) as err:
        load_config(SafetyServiceConfig, overrides=["staleness.body_parts_hard_s=0.01"], env={})
    assert "staleness" in err.value.field
    cfg = load_config(SafetyServiceConfig, overrides=["filter.mode=cbf", "rate_hz=100"], env={})
    assert cfg.filter.to_filter_config().mode == "cbf" and cfg.rate_hz == 100


def test_status_is_built_only_when_due_and_its_seq_counts_published_messages(service):
    now = time.time_ns()
    mono = time.monotonic_ns()
    inputs = (Inbound(_state(now), mono), Inbound(_parts(now, [[2, 2, 1]]), mono), Inbound(_perf(now, np.zeros(7)), mono))
    seqs = []
    for k in range(6):
        cmd, status = service.cycle(mono, now, *inputs, want_status=(k % 3 == 0))
        assert cmd.status == "ok"
        assert (status is None) == (k % 3 != 0)
        if status is not None:
            seqs.append(status.header.seq)
    assert seqs == [0, 1]
    # The stop path follows the same rule.
    cmd, status = service.cycle(mono, now, None, *inputs[1:], want_status=False)
    assert cmd.status == "stop" and status is None


@pytest.mark.parametrize("horizon, reach", [(None, 0.0198), (0.05, 9.9 * (0.05 - 9.9 / 4950))])
def test_acceleration_window_is_what_the_shaping_stage_delivers_in_the_horizon(horizon, reach):
    """At rest, the jerk-limited bridge reaches 9.9 * (T - 9.9 / 4950) in T (None: one 4 ms cycle)."""
    service = SafetyService(SafetyServiceConfig(accel_horizon_s=horizon))
    from shared.robot.braking import settle_reach

    now = time.time_ns()
    cmd, _ = _run(service, _state(now), _parts(now, [[2.0, 2.0, 1.0]]), _perf(now, np.full(7, 1.0)))
    T = 0.004 if horizon is None else horizon
    assert float(settle_reach(T, 9.9, 4950.0)) == pytest.approx(reach)
    np.testing.assert_allclose(cmd.qdot, np.minimum(reach, 1.0), rtol=1e-3)


@pytest.mark.parametrize("mode,stale", [("fault", False), ("moving", True), ("stopped", True)])
def test_a_faulted_or_stale_robot_state_counts_as_missing(service, mode, stale):
    now = time.time_ns()
    st = _state(now)
    st.mode, st.stale, st.fault = mode, stale, "reflex: joint_motion_generator_velocity_discontinuity" if mode == "fault" else ""
    cmd, status = _run(service, st, _parts(now, [[2.0, 2.0, 1.0]]), _perf(now, np.full(7, 0.01)))
    assert cmd.status == "stop" and not np.any(cmd.qdot)
    kind = StopKind.ROBOT_FAULT if mode == "fault" else StopKind.ROBOT_STATE_STALE
    assert service.last_stop.kind is kind
    assert status.stop_reason == ("robot fault (reflex: joint_motion_generator_velocity_discontinuity)"
                                  if mode == "fault" else "robot state stale (state stale)")
    assert status.stale["robot_state"]


def test_a_stopped_robot_at_rest_is_commanded(service):
    """Mode stopped (at rest before the first command) is a valid state, not a deadlock."""
    now = time.time_ns()
    st = _state(now)
    st.mode = "stopped"
    cmd, _ = _run(service, st, _parts(now, [[2.0, 2.0, 1.0]]), _perf(now, np.full(7, 0.01)))
    assert cmd.status == "ok"
    np.testing.assert_allclose(cmd.qdot, 0.01)


def test_two_publishers_on_body_parts_stop_until_the_hold_passes(service):
    """Interleaved body-part sequence numbers (a second publisher with the perception
    certificate) -> controlled stop, for second_publisher_hold_s after the last one."""
    now = time.time_ns()
    qdot = np.full(7, 0.05)
    args = (_state(now), _parts(now, [[2.0, 2.0, 1.0]]), _perf(now, qdot))
    mono = time.monotonic_ns()
    guard = service.parts_guard
    assert guard.admit(10, mono) and guard.admit(900_000_000, mono)  # the rogue jumps ahead
    assert not guard.admit(11, mono)  # the real perception's next one: interleaved
    cmd, status = _run(service, *args)
    assert cmd.status == "stop" and not np.any(cmd.qdot)
    assert service.last_stop.kind is StopKind.SECOND_PUBLISHER and status.stale.get("body_parts")
    assert status.stop_reason == "two publishers on body_parts (1 non-advancing sequence numbers)"
    # once nothing interleaves for the hold, filtering resumes
    guard.last_interleaved_ns = time.monotonic_ns() - int((service.config.second_publisher_hold_s + 0.01) * 1e9)
    cmd, _ = _run(service, *args)
    assert cmd.status == "ok"
    np.testing.assert_allclose(cmd.qdot, qdot)


def test_decoded_messages_take_the_fused_first_pass(service):
    """What the service hands its step from decoded wire messages (float64 arrays, the
    separation margin's positions and radii) is what the fused first pass takes
    (services.safety.fused), so the service's cycles run it; the same cycle through the
    separate calls gives the same command."""
    from shared.wire import decode

    if service.step.fused is None:
        pytest.skip("numba kernels disabled")
    fused = service.step.fused
    taken = []
    real = fused.rows
    fused.rows = lambda *a: taken.append(real(*a) is not None) or real(*a)
    now = time.time_ns()
    wire = [decode(encode(m)) for m in (
        _state(now), _parts(now, [EE + [0.15, 0, 0], EE + [0, 0.3, 0]], velocities=[[-0.3, 0, 0], [0, 0, 0]],
                            names=["head", "right_hand"], priorities=[0, 2]),
        _perf(now, np.full(7, 0.3)))]
    mono, wall = time.monotonic_ns(), time.time_ns()  # one instant for both: the same ages and margins
    inbound = [Inbound(m, mono) for m in wire]
    cmd, _ = service.cycle(mono, wall, *inbound)
    assert taken == [True]
    service.step.fused = None
    try:
        again, _ = service.cycle(mono, wall, *inbound)
    finally:
        service.step.fused = fused
    assert cmd.status == again.status and cmd.status != "ok"  # the head in the way: the stages ran
    np.testing.assert_array_equal(cmd.qdot, again.qdot)


def test_separated_spheres_from_the_kernel_are_the_checked_reference(service, monkeypatch):
    """Decoded messages take the compiled separation (flagged checked, so the obstacles skip
    their checks); the same cycle with the NumPy separation, checked by the obstacles, gives the
    same command bit for bit. A separated sphere that is not finite is refused by name: a stop."""
    from services.safety import separation
    from services.safety import service as service_module
    from shared.wire import decode

    now = time.time_ns()
    wire = [decode(encode(m)) for m in (
        _state(now), _parts(now, [EE + [0.15, 0, 0], EE + [0, 0.3, 0]], velocities=[[-0.3, 0, 0], [0, 0, 3.0]],
                            names=["head", "right_hand"], priorities=[0, 2], ages=[0.01, 0.02]),
        _perf(now, np.full(7, 0.3)))]
    mono, wall = time.monotonic_ns(), time.time_ns()
    inbound = [Inbound(m, mono) for m in wire]
    flags = []
    real = service_module.separate_checked
    monkeypatch.setattr(service_module, "separate_checked", lambda *a: flags.append(real(*a)[3]) or real(*a))
    cmd, status = service.cycle(mono, wall, *inbound)
    assert flags == [separation.kernels.ENABLED]
    monkeypatch.setattr(service_module, "separate_checked", lambda *a: (*separation.separate(*a), False))
    again, status_again = service.cycle(mono, wall, *inbound)
    assert cmd.status == again.status and cmd.status != "ok"
    np.testing.assert_array_equal(cmd.qdot, again.qdot)
    assert status.margins == status_again.margins and status.margins["right_hand"] > status.margins["head"] > 0
    monkeypatch.setattr(service_module, "separate_checked",
                        lambda *a: (np.full((2, 3), np.nan), *separation.separate(*a)[1:], False))
    stop, stop_status = service.cycle(mono, wall, *inbound)
    assert stop.status == "stop" and not stop.qdot.any()
    assert stop_status.stop_reason.startswith("filter error") and "obstacles.positions" in stop_status.stop_reason
