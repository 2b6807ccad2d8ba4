"""The robot bridge and the controller as real processes on a loopback Zenoh router.

``python -m services.robot_bridge`` (and ``python -m services.controller``) run as
subprocesses connected in client mode to the ``router`` fixture on 127.0.0.1; the test is a
plain bus client that publishes commands and watches ``RobotState`` / ``qdot_perf``. Every
subprocess is killed in a ``finally`` whatever happens; waits are bounded polling loops.

Timing bounds carry slack for a loaded two-core CI machine; the numbers actually measured are
printed (``pytest -s``).
"""

from __future__ import annotations

import math
import re
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import msgpack
import numpy as np
import pytest

from services.robot_bridge.config import DEFAULT_Q0
from shared.bus import Bus
from shared.wire import (
    NEVER_COMMANDED_AGE_S,
    JointVelocityCommand,
    Keys,
    RobotState,
    decode,
    encode,
    make_header,
    to_wire,
)
from support import REPO, client, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

CELL = "bridgetest"
KEYS = Keys(CELL)
Q0 = np.array(DEFAULT_Q0)
A_MAX = 10.0
WATCHDOG_S = 0.05
STATE_HZ = 250.0
#: Extra time allowed on top of the ideal bound for scheduling on a busy machine.
SLACK_S = 0.15


class ServiceProcess:
    """``python -m services.<name> --set bus.connect=[endpoint] --set bus.cell=CELL ...``."""

    def __init__(self, name: str, endpoint: str, *sets: str) -> None:
        argv = [sys.executable, "-m", f"services.{name}",
                "--set", f'bus.connect=["{endpoint}"]', "--set", f"bus.cell={CELL}"]
        for item in sets:
            argv += ["--set", item]
        self.name = name
        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True,  # never gets pytest's Ctrl-C; killed by pid in close()
        )
        self._pump = threading.Thread(target=self._read, daemon=True)
        self._pump.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    @property
    def running(self) -> bool:
        return self.proc.poll() is None

    def terminate(self, timeout: float = 10.0) -> tuple[int, float]:
        """SIGTERM; returns (exit code, seconds it took). Killed if it does not exit."""
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.close()
            raise AssertionError(f"{self.name} did not exit within {timeout} s:\n{self.output}") from None
        self._pump.join(2.0)
        return rc, time.monotonic() - t0

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self._pump.join(2.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


@contextmanager
def service(name: str, endpoint: str, *sets: str) -> Iterator[ServiceProcess]:
    proc = ServiceProcess(name, endpoint, *sets)
    try:
        yield proc
    finally:
        proc.close()


class Recorder:
    """Every decoded message of one key with its arrival time (monotonic ns)."""

    def __init__(self, bus: Bus, key: str, message_type: type) -> None:
        self.items: list[tuple[int, object]] = []
        self.bad = 0
        self._type = message_type
        bus.subscribe(key, self._on)

    def _on(self, rec) -> None:
        try:
            self.items.append((rec.recv_ns, decode(rec.payload, self._type)))
        except Exception:
            self.bad += 1

    def since(self, t_ns: int) -> list:
        return [m for t, m in list(self.items) if t >= t_ns]

    def timed_since(self, t_ns: int) -> list[tuple[int, object]]:
        return [(t, m) for t, m in list(self.items) if t >= t_ns]

    @property
    def last(self):
        return self.items[-1][1] if self.items else None

    def wait_first(self, timeout: float) -> bool:
        return wait_until(lambda: bool(self.items), timeout)


def command(qdot, seq: int, source: str = "safety", parts_ns: int = 0) -> JointVelocityCommand:
    # state_stamp_ns: "computed from a state of 2 ms ago" on this host's clock, which is the
    # bridge's (it rejects commands from states older than 50 ms when it applies them).
    return JointVelocityCommand(
        header=make_header(seq), qdot=np.asarray(qdot, dtype=float), source=source,
        status="ok" if source == "safety" else "", body_parts_stamp_ns=parts_ns,
        state_stamp_ns=time.time_ns() - 2_000_000,
    )


def stream(pub, qdot, duration_s: float, hz: float = 100.0, source: str = "safety", parts_ns: int = 0,
           seq0: int = 0) -> tuple[int, list[JointVelocityCommand]]:
    """Publish ``qdot`` at ``hz`` for ``duration_s``; returns (monotonic ns of the last put, messages)."""
    sent = []
    n = max(1, int(duration_s * hz))
    last = time.monotonic_ns()
    for i in range(n):
        msg = command(qdot, seq0 + i, source, parts_ns)
        pub.put(encode(msg))
        last = time.monotonic_ns()
        sent.append(msg)
        time.sleep(1.0 / hz)
    return last, sent


def start_bridge_and_wait(endpoint: str, bus: Bus, *sets: str):
    """(process, state recorder) once the bridge publishes its state."""
    states = Recorder(bus, KEYS.robot_state, RobotState)
    # The bridge takes qdot_safe only while exactly one safety liveliness token is alive: this
    # test session stands in for the safety service.
    if not getattr(bus, "_safety_token", None):
        bus._safety_token = bus.declare_liveliness(KEYS.instance("safety", bus.zid))
    proc = ServiceProcess("robot_bridge", endpoint, *sets)
    if not states.wait_first(20.0):
        proc.close()
        raise AssertionError(f"no RobotState from the bridge within 20 s:\n{proc.output}")
    return proc, states


# ---- (1) + (4) state rate, SIGTERM ------------------------------------------------------------


def test_bridge_publishes_state_at_state_hz_and_exits_cleanly_on_sigterm(router):
    with client(router.endpoint, CELL) as bus:
        proc, states = start_bridge_and_wait(router.endpoint, bus)
        try:
            time.sleep(0.3)  # past start-up
            t0 = time.monotonic_ns()
            time.sleep(2.0)
            window = states.timed_since(t0)
            rate = len(window) / ((window[-1][0] - t0) / 1e9)
            print(f"\nRobotState rate: {rate:.1f} Hz (configured {STATE_HZ:g})")
            assert 0.7 * STATE_HZ <= rate <= 1.1 * STATE_HZ, rate  # slack: CI cores are shared
            gaps = np.diff([t for t, _ in window]) / 1e6
            print(f"state gaps: median {np.median(gaps):.2f} ms, max {gaps.max():.2f} ms")
            msgs = [m for _, m in window]
            seqs = [m.header.seq for m in msgs]
            assert seqs == sorted(seqs)
            s = msgs[-1]
            np.testing.assert_allclose(s.q, Q0)
            assert not np.any(s.dq) and s.mode == "stopped" and s.backend == "sim"
            assert s.command_age_s == NEVER_COMMANDED_AGE_S and s.last_command_stamp_ns == 0
            assert 0.3 < s.ee_position[0] < 0.6 and states.bad == 0

            rc, took = proc.terminate()
            print(f"SIGTERM -> exit {rc} in {took:.3f} s")
            assert rc == 0 and took < 5.0, proc.output
            assert "robot_bridge: stopped" in proc.output
        finally:
            proc.close()


# ---- (2) qdot_safe moves it, silence stops it -------------------------------------------------


def test_qdot_safe_moves_the_robot_and_silence_stops_it_within_the_bound(router):
    qdot = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.5])
    parts_ns = time.time_ns() - 16_000_000
    with client(router.endpoint, CELL) as bus:
        proc, states = start_bridge_and_wait(router.endpoint, bus)
        try:
            pub = bus.publisher(KEYS.qdot_safe)
            t_start = time.monotonic_ns()
            t_last, sent = stream(pub, qdot, 0.6, parts_ns=parts_ns)
            moving = [s for s in states.since(t_start) if s.mode == "moving"]
            assert moving, proc.output
            s = moving[-1]
            np.testing.assert_allclose(s.dq, qdot, atol=1e-9)
            assert s.q[0] > Q0[0] + 0.3 and s.q[6] < Q0[6] - 0.15, s.q
            assert s.last_command_stamp_ns in {m.header.stamp_ns for m in sent}
            assert s.last_body_parts_stamp_ns == parts_ns
            assert s.command_age_s < WATCHDOG_S

            # silence: the watchdog times out, then the ramp to zero at 10 rad/s^2
            assert wait_until(lambda: (states.last.mode == "stopped" and not np.any(states.last.dq)), 3.0)
            after = states.timed_since(t_last)
            t_rest, first_rest = next((t, m) for t, m in after if m.mode == "stopped" and not np.any(m.dq))
            # Measured on the bridge's clock (state stamp) from the last command's stamp, so the
            # observer's own delivery and scheduling delays do not count against the bridge.
            rest_s = (first_rest.header.stamp_ns - sent[-1].header.stamp_ns) / 1e9
            bound = WATCHDOG_S + np.max(np.abs(qdot)) / A_MAX
            print(f"\nlast qdot_safe -> at rest: {rest_s * 1e3:.1f} ms (ideal bound {bound * 1e3:.0f} ms)")
            assert rest_s <= bound + SLACK_S, rest_s
            assert rest_s >= WATCHDOG_S  # it did not stop before the timeout either

            # the ramp: |dq| never increases and never changes faster than a_max
            ramp = [m for t, m in after if t <= t_rest]
            for a, b in zip(ramp, ramp[1:]):
                dt = (b.header.stamp_ns - a.header.stamp_ns) / 1e9
                assert np.all(np.abs(b.dq) <= np.abs(a.dq) + 1e-12)
                assert np.all(np.abs(b.dq - a.dq) <= A_MAX * (dt + 0.003) + 1e-9), (a.dq, b.dq, dt)
            assert {"moving", "stopping", "stopped"} <= {m.mode for _, m in after}
            q_rest = states.last.q.copy()
            time.sleep(0.2)
            np.testing.assert_allclose(states.last.q, q_rest)  # and it stays there

            rc, _ = proc.terminate()
            assert rc == 0, proc.output
            assert "contract violations" not in proc.output
        finally:
            proc.close()


# ---- (3) nothing else moves it ------------------------------------------------------------------


def _nan_payload(seq: int) -> bytes:
    wire = to_wire(command(np.full(7, 0.5), seq))
    wire["qdot"][3] = float("nan")
    return msgpack.packb(wire, use_bin_type=True)


def test_only_safety_commands_on_qdot_safe_move_the_robot(router):
    fast = np.full(7, 0.5)
    with client(router.endpoint, CELL) as bus:
        proc, states = start_bridge_and_wait(router.endpoint, bus)
        try:
            safe_pub = bus.publisher(KEYS.qdot_safe)
            perf_pub = bus.publisher(KEYS.qdot_perf)
            t0 = time.monotonic_ns()
            rng = np.random.default_rng(7)
            for i in range(40):  # ~0.6 s of everything that must not move the arm
                perf_pub.put(encode(command(fast, i, source="controller")))  # wrong key
                bad = [
                    encode(command(fast, i, source="controller")),  # wrong source
                    secrets.token_bytes(int(rng.integers(1, 200))),  # not msgpack
                    _nan_payload(i),  # NaN
                    encode(command(np.full(3, 0.5), i)),  # wrong joint count
                    encode(RobotState(make_header(i), Q0, np.zeros(7), np.zeros(3), "moving")),  # wrong type
                ]
                for payload in bad:
                    safe_pub.put(payload)
                    time.sleep(0.003)  # the bridge keeps only the newest sample per 1 ms period
            time.sleep(0.1)
            seen = states.since(t0)
            assert len(seen) > 100 and proc.running, proc.output
            for s in seen:
                np.testing.assert_allclose(s.q, Q0)
                assert not np.any(s.dq) and s.mode == "stopped"
                assert s.command_age_s == NEVER_COMMANDED_AGE_S
            assert "rejected message on qdot_safe" in proc.output, proc.output

            # still alive and listening: a proper command moves it
            t1 = time.monotonic_ns()
            stream(safe_pub, np.array([0.2, 0, 0, 0, 0, 0, 0]), 0.3, seq0=1000)  # seq advances past the bad ones
            assert any(s.mode == "moving" and s.q[0] > Q0[0] for s in states.since(t1)), proc.output

            rc, _ = proc.terminate()
            assert rc == 0, proc.output
            rejected = re.search(r"commands accepted (\d+), rejected (\d+)", proc.output)
            assert rejected, proc.output
            accepted, bad = map(int, rejected.groups())
            print(f"\nbridge: accepted {accepted}, rejected {bad} (sent 30 good, 200 bad on qdot_safe)")
            assert 20 <= accepted <= 30 and bad >= 150  # a few may be lost or overwritten in flight
        finally:
            proc.close()


# ---- (4) SIGTERM while moving ------------------------------------------------------------------


def test_sigterm_while_moving_ramps_down_and_exits_zero(router):
    qdot = np.array([0.0, 0.0, 0.0, 0.0, 1.5, 0.0, 0.0])
    with client(router.endpoint, CELL) as bus:
        proc, states = start_bridge_and_wait(router.endpoint, bus)
        try:
            pub = bus.publisher(KEYS.qdot_safe)
            stop = threading.Event()

            def keep_commanding():
                i = 0
                while not stop.is_set():
                    pub.put(encode(command(qdot, i)))
                    i += 1
                    time.sleep(0.01)

            feeder = threading.Thread(target=keep_commanding, daemon=True)
            feeder.start()
            try:
                assert wait_until(lambda: states.last is not None and np.allclose(states.last.dq, qdot), 3.0)
                t_term = time.monotonic_ns()
                rc, took = proc.terminate()  # commands keep coming: the bridge must ignore them
            finally:
                stop.set()
                feeder.join(2.0)
            print(f"\nSIGTERM while moving at 1.5 rad/s -> exit {rc} in {took:.3f} s")
            assert rc == 0 and took < 5.0, proc.output
            final = states.timed_since(t_term)
            assert final, "the bridge publishes its state while ramping down"
            last = final[-1][1]
            assert last.mode == "stopped" and not np.any(last.dq), last
            ramp = [m.dq[4] for _, m in final]
            assert all(b <= a + 1e-12 for a, b in zip(ramp, ramp[1:]))  # a ramp, no jump back up
            assert "backend brakes" not in proc.output  # it got to rest within its own budget
        finally:
            proc.close()


# ---- (5) controller + bridge --------------------------------------------------------------------


def test_controller_publishes_qdot_perf_at_rate_following_the_trajectory(router):
    center, radius, period = np.array([0.45, 0.0, 0.45]), 0.1, 8.0
    omega = 2 * math.pi / period
    with client(router.endpoint, CELL) as bus:
        perf = Recorder(bus, KEYS.qdot_perf, JointVelocityCommand)
        alive = bus.watch_liveliness(KEYS.liveliness("controller"))
        with service("controller", router.endpoint) as controller:
            assert alive.wait_for(KEYS.liveliness("controller"), True, timeout=20.0), controller.output
            time.sleep(0.3)
            assert not perf.items, "no qdot_perf without a robot state"
            assert "no robot state" in controller.output

            bridge, states = start_bridge_and_wait(router.endpoint, bus)
            try:
                assert perf.wait_first(10.0), controller.output
                time.sleep(0.3)
                t0 = time.monotonic_ns()
                time.sleep(1.5)
                window = perf.timed_since(t0)
                rate = len(window) / ((window[-1][0] - t0) / 1e9)
                print(f"\nqdot_perf rate: {rate:.1f} Hz (configured 100)")
                assert 70.0 <= rate <= 110.0, rate
                msgs = [m for _, m in window]
                state_stamps = {s.header.stamp_ns for s in states.since(0)}
                angles, stamps = [], []
                for m in msgs:
                    assert m.source == "controller" and m.status == ""
                    assert np.all(np.isfinite(m.qdot)) and np.any(m.qdot)
                    rel = m.p_des - center
                    assert abs(rel[2]) < 1e-12 and math.hypot(rel[0], rel[1]) == pytest.approx(radius)
                    assert np.linalg.norm(m.pdot_des) == pytest.approx(radius * omega)
                    assert abs(np.dot(rel, m.pdot_des)) < 1e-12  # tangent to the circle
                    assert m.state_stamp_ns in state_stamps
                    angles.append(math.atan2(rel[1], rel[0]))
                    stamps.append(m.header.stamp_ns / 1e9)
                # p_des advances at the trajectory's angular speed in the controller's clock
                slope = np.polyfit(np.array(stamps) - stamps[0], np.unwrap(angles), 1)[0]
                print(f"p_des angular speed {slope:.4f} rad/s (trajectory {omega:.4f})")
                assert slope == pytest.approx(omega, rel=0.02)
                # qdot_perf is not a robot command: the bridge never applied it
                last = states.last
                np.testing.assert_allclose(last.q, Q0)
                assert last.command_age_s == NEVER_COMMANDED_AGE_S

                rc_c, _ = controller.terminate()
                rc_b, _ = bridge.terminate()
                assert rc_c == 0, controller.output
                assert rc_b == 0, bridge.output
            finally:
                bridge.close()


def test_a_second_bridge_in_the_same_cell_refuses_to_start(router):
    with service("robot_bridge", router.endpoint) as first:
        with client(router.endpoint, CELL) as bus:
            assert wait_until(lambda: bool(bus.alive_now(f"hcbf/{CELL}/alive/robot_bridge", timeout=0.5)), 20)
        with service("robot_bridge", router.endpoint) as second:
            rc = second.proc.wait(timeout=30)
            assert rc == 1, second.output
            assert "already alive" in second.output
        assert first.running


def test_hcbf_robot_recover_clears_a_latched_fault(router):
    """Interleaved sequences latch a fault; ``hcbf robot recover`` clears it; then new commands move."""
    import subprocess
    import sys

    with client(router.endpoint, CELL) as bus:
        proc, states = start_bridge_and_wait(router.endpoint, bus)
        try:
            pub = bus.publisher(KEYS.qdot_safe)
            stream(pub, np.full(7, 0.1), 0.1, seq0=100)
            stream(pub, np.full(7, 0.1), 0.05, seq0=0)  # a second publisher's numbers
            assert wait_until(lambda: states.last.mode == "fault", 3.0), proc.output
            assert "second publisher" in states.last.fault
            out = subprocess.run(
                [sys.executable, "-m", "hcbf.cli", "robot", "recover", "--cell", CELL, "--connect", router.endpoint],
                capture_output=True, text=True, timeout=30,
            )
            assert out.returncode == 0, out.stderr + proc.output
            assert wait_until(lambda: states.last.mode == "stopped" and states.last.fault == "", 3.0)
            proc.terminate()
        finally:
            proc.close()
