"""The whole stack as processes through a loopback router (issue: distributed stack, item 6).

Each test starts a router and the four services (``hcbf.stack.Stack``) on a free 127.0.0.1
port, watches them with a read-only bus client, and always tears everything down.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import msgpack
import numpy as np
import pytest
import yaml

from hcbf.stack import Stack, StackMonitor
from shared.bus import Bus
from shared.wire import SCHEMA_VERSION, Keys, RobotState, SafetyStatus, decode
from support import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

FAR_SCENARIO = {
    "duration": 30.0,
    "trajectory": {"type": "circle_xy", "center": [0.45, 0.0, 0.45], "radius": 0.08, "period": 6.0},
    "obstacles": [
        {"name": "head", "priority": 0, "radius": 0.1, "motion": {"type": "static", "start": [-1.5, 1.5, 1.6]}},
        {"name": "right_hand", "priority": 1, "radius": 0.05, "motion": {"type": "static", "start": [-1.5, 1.2, 1.1]}},
    ],
}

APPROACH_SCENARIO = {
    "duration": 30.0,
    "trajectory": {"type": "hold", "position": [0.45, 0.0, 0.45]},
    "obstacles": [
        {"name": "head", "priority": 0, "radius": 0.1,
         "motion": {"type": "waypoints", "points": [[0, 0.95, 0.0, 0.5], [3, 0.95, 0.0, 0.5], [9, 0.45, 0.0, 0.5]]}},
        {"name": "right_hand", "priority": 1, "radius": 0.05,
         "motion": {"type": "spring_damper", "start": [0.5, -0.5, 0.4], "k": 2.0, "b": 0.2, "vmax": 0.1}},
    ],
}


def _scenario(tmp_path, data, name="s.yaml") -> str:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return str(path)


class Watch:
    """Monitor + newest robot state and safety status, on one bus client."""

    def __init__(self, stack: Stack) -> None:
        self.bus = Bus(stack.bus_config())
        self.monitor = StackMonitor(self.bus, stack.cell)
        self.keys = Keys(stack.cell)

    def state(self) -> RobotState | None:
        return self.monitor.last_state

    def status(self) -> SafetyStatus | None:
        return self.monitor.last_status

    def wait_for(self, predicate, timeout: float, what: str):
        return wait_for(predicate, timeout, what)

    def close(self) -> None:
        self.monitor.close()
        self.bus.close()


@pytest.fixture()
def far_stack(tmp_path):
    stack = Stack(_scenario(tmp_path, FAR_SCENARIO), cell="itest", workdir=tmp_path / "run")
    with stack:
        watch = Watch(stack)
        try:
            yield stack, watch
        finally:
            watch.close()


def _moving(watch: Watch) -> bool:
    st = watch.state()
    return st is not None and float(np.abs(st.dq).max()) > 1e-3


def test_tracks_trajectory_with_no_person_near(far_stack):
    stack, watch = far_stack
    watch.wait_for(lambda: watch.status() is not None and watch.status().status == "ok", 30, "safety status ok")
    errors = []
    perf = watch.bus.latest(watch.keys.qdot_perf)
    from shared.wire import JointVelocityCommand

    time.sleep(6.0)  # past the transient from q0 onto the circle
    statuses = []
    for _ in range(50):
        st, cmd, status = watch.state(), perf.get(), watch.status()
        if st is not None and cmd is not None:
            p_des = decode(cmd.payload, JointVelocityCommand).p_des
            errors.append(float(np.linalg.norm(st.ee_position - p_des)))
        statuses.append((status.status, status.stop_reason, {k: v for k, v in status.stale.items() if v}))
        time.sleep(0.05)
    assert errors and np.median(errors) < 0.03, f"tracking error median {np.median(errors):.3f} m"
    # Nobody near: the filter passes the command through. A status sample may say stop when an
    # input was late on a loaded machine (the staleness guard doing its job): counted, and the
    # reasons shown, instead of one sample deciding.
    not_ok = [s for s in statuses if s[0] != "ok"]
    assert len(not_ok) <= len(statuses) // 5, f"{len(not_ok)} of {len(statuses)} status samples not ok: {not_ok[:5]}"
    assert watch.monitor.non_finite_commands == 0
    lat = watch.monitor.latency_summary()
    assert lat["samples"] > 0 and lat["median"] < 50.0, lat


def test_head_never_violated_while_hand_may_be_relaxed(tmp_path):
    stack = Stack(_scenario(tmp_path, APPROACH_SCENARIO), cell="itest", workdir=tmp_path / "run")
    with stack:
        watch = Watch(stack)
        try:
            watch.wait_for(lambda: watch.status() is not None and watch.status().status != "stop", 30, "filtering")
            time.sleep(12.0)
            d = dict(watch.monitor.d_min)
        finally:
            watch.close()
    assert "head" in d and "right_hand" in d, d
    # The service keeps a 2 cm margin (epsilon); the head must never be reached.
    assert d["head"] > 0.0, f"head d_min {d['head']:.4f} m"
    print(f"\nhead d_min {d['head']:.3f} m, hand d_min {d['right_hand']:.3f} m")


def test_killing_safety_brings_the_robot_to_rest(far_stack):
    stack, watch = far_stack
    watch.wait_for(lambda: _moving(watch), 30, "the robot to move")
    dq_max = float(np.abs(watch.state().dq).max())
    stack.processes["safety"].proc.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    bound = 0.05 + dq_max / 10.0  # watchdog + deceleration at 10 rad/s^2
    watch.wait_for(lambda: not _moving(watch) and watch.state().mode == "stopped", bound + 2.0, "rest")
    elapsed = time.monotonic() - t_kill
    print(f"\nat rest {elapsed * 1000:.0f} ms after killing safety (bound {bound * 1000:.0f} ms + delivery)")
    assert elapsed < bound + 0.5


def test_killing_perception_applies_stale_policy_and_restart_resumes(far_stack):
    stack, watch = far_stack
    watch.wait_for(lambda: watch.status() is not None and watch.status().status == "ok", 30, "status ok")
    stack.processes["perception"].kill()
    st = watch.wait_for(
        lambda: (s := watch.status()) is not None and s.status == "stop" and "body parts" in s.stop_reason and s,
        5.0, "a stale-perception stop",
    )
    assert st.stale.get("body_parts") is True
    stack.restart("perception")
    watch.wait_for(lambda: watch.status().status == "ok", 30, "normal operation after restart")


def test_router_restart_services_reconnect(far_stack):
    stack, watch = far_stack
    watch.wait_for(lambda: watch.status() is not None and watch.status().status == "ok", 30, "status ok")
    stack.restart("router")
    before = watch.monitor.counts.get("qdot_safe", 0)
    watch.wait_for(lambda: watch.monitor.counts.get("qdot_safe", 0) > before + 50, 30, "commands after router restart")
    watch.wait_for(lambda: watch.status().status == "ok", 30, "status ok after router restart")
    assert all(p.alive for p in stack.processes.values()), "no service restarted itself or died"


def _bad_payloads(keys: Keys) -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(0)
    nan_state = msgpack.packb({"type": "robot_state", "schema": SCHEMA_VERSION, "stamp_ns": time.time_ns(),
                               "seq": 1, "frame": "base", "q": [float("nan")] * 7, "dq": [0.0] * 7,
                               "ee_position": [0.0] * 3, "mode": "moving", "command_age_s": 0.0,
                               "backend": "sim", "last_command_stamp_ns": 0, "last_body_parts_stamp_ns": 0,
                               "stale": False, "fault": "", "clock_offset_s": 0.0})
    wrong_version = msgpack.packb({"type": "robot_state", "schema": 99, "stamp_ns": 1, "seq": 1})
    wrong_shape = msgpack.packb({"type": "joint_velocity_command", "schema": SCHEMA_VERSION, "stamp_ns": time.time_ns(),
                                 "seq": 1, "frame": "base", "qdot": [0.1] * 3, "source": "safety"})
    huge = msgpack.packb({"type": "body_parts", "schema": SCHEMA_VERSION, "stamp_ns": time.time_ns(), "seq": 1,
                          "frame": "base", "names": ["x"] * 100_000, "positions": [[0.0, 0.0, 0.0]] * 100_000})
    payloads = []
    for key in (keys.robot_state, keys.body_parts, keys.qdot_perf, keys.qdot_safe, keys.safety_status,
                keys.perception_status):
        payloads += [(key, rng.bytes(64)), (key, b""), (key, nan_state), (key, wrong_version), (key, wrong_shape),
                     (key, huge[:1_000_000])]
    return payloads


def _owner_bus(stack: Stack, key: str, _cache: dict = {}) -> Bus:
    """A bus with the identity allowed to put ``key`` (one per identity and stack)."""
    from shared.security.acl import grants

    owner = next(i for i, g in grants(stack.cell).items() if key in g.put and i not in ("replay", "router"))
    cache_key = (id(stack), owner)
    bus = _cache.get(cache_key)
    if bus is None or bus.closed:
        bus = _cache[cache_key] = Bus(stack.bus_config(identity=owner))
    return bus


def test_bad_payloads_on_every_key(far_stack):
    stack, watch = far_stack
    watch.wait_for(lambda: watch.status() is not None and watch.status().status == "ok", 30, "status ok")
    payloads = _bad_payloads(watch.keys)
    stop = threading.Event()
    # Secure stack: the ACL drops puts by anyone but a key's owner, so the garbage comes from
    # each key's own identity (a compromised service): the decoders must still survive it.
    owners = {key: _owner_bus(stack, key) for key in {k for k, _ in payloads}}

    def flood():
        while not stop.is_set():
            for key, payload in payloads:
                owners[key].put(key, payload)
            time.sleep(0.01)

    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        time.sleep(3.0)
    finally:
        stop.set()
        thread.join(5)
        for bus in set(owners.values()):
            if bus is not watch.bus:
                bus.close()
    assert all(p.alive for p in stack.processes.values()), {n: p.tail() for n, p in stack.processes.items() if not p.alive}
    status = watch.wait_for(lambda: (s := watch.status()) is not None and sum(s.bad_messages.values()) > 0 and s,
                            5, "safety to count bad messages")
    assert {"robot_state", "body_parts", "qdot_perf"} & set(status.bad_messages)
    assert watch.monitor.non_finite_commands == 0
    st = watch.state()
    assert st is not None and np.isfinite(st.q).all() and np.isfinite(st.dq).all()
    # Normal operation continues once the garbage stops.
    watch.wait_for(lambda: watch.status().status == "ok", 10, "status ok after the flood")


def test_stalled_safety_command_is_not_repeated_past_the_watchdog(far_stack):
    """Missed control deadline (issue 13): SIGSTOP the safety service mid-motion. Its last
    command is used for at most the watchdog (50 ms) after it arrived, then the arm brakes in
    minimum time and stays at rest for as long as safety is stalled; it moves again only on new
    commands after SIGCONT."""
    from services.robot_bridge.config import RobotBridgeConfig
    from shared.robot.braking import stop_time

    stack, watch = far_stack
    watch.wait_for(lambda: _moving(watch), 30, "the robot to move")
    cfg = RobotBridgeConfig()
    seen: list[tuple[float, RobotState]] = []
    sub = watch.bus.subscribe(watch.keys.robot_state, lambda r: seen.append((time.monotonic(), decode(r.payload, RobotState))))
    safety = stack.processes["safety"].proc
    dq0 = np.abs(watch.state().dq)
    bound = cfg.watchdog_s + float(np.max(stop_time(dq0, 0.0, cfg.max_acceleration, cfg.max_jerk))) + 0.15
    safety.send_signal(signal.SIGSTOP)
    t_stop = time.monotonic()
    try:
        time.sleep(bound + 1.5)  # far longer than the watchdog: a repeated command would show
        stalled = [(t - t_stop, s) for t, s in list(seen) if t > t_stop]
    finally:
        safety.send_signal(signal.SIGCONT)
    after = [s for dt, s in stalled if dt > bound]
    assert len(after) > 100, f"only {len(after)} states while safety was stalled"
    assert all(float(np.abs(s.dq).max()) <= 1e-3 for s in after), "the arm moved past the watchdog bound"
    assert all(s.mode == "stopped" and s.command_age_s > cfg.watchdog_s for s in after)
    # the command the bridge last used is older than the stall: nothing new arrived meanwhile
    assert len({s.last_command_stamp_ns for s in after}) == 1
    watch.wait_for(lambda: _moving(watch), 30, "motion after SIGCONT")
    sub.close()
