"""``python -m services.perception`` against a real Python Zenoh router on 127.0.0.1.

Every service process is started in its own session and killed at teardown whatever
happened; every Bus is closed by a ``with`` block; waits are bounded polling loops.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from shared.bus import Bus, Received
from shared.recording import RecordingWriter
from shared.wire import BodyParts, Keys, PerceptionStatus, RobotState, decode, encode, make_header
from support import REPO, client, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

CELL = "perc"
KEYS = Keys(CELL)
EE = np.array([0.45, 0.0, 0.45])


class Perception:
    """The service as a subprocess; its stderr goes to a file (read on failure)."""

    def __init__(self, endpoint: str, *sets: str) -> None:
        self._log = tempfile.TemporaryFile(mode="w+")
        args = ["--set", f"bus.connect={json.dumps([endpoint])}", "--set", f"bus.cell={CELL}"]
        for s in sets:
            args += ["--set", s]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.perception", *args],
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )

    def output(self) -> str:
        self._log.seek(0)
        return self._log.read()

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait(timeout=10)
        finally:
            self._log.close()


@contextmanager
def perception(endpoint: str, *sets: str) -> Iterator[Perception]:
    p = Perception(endpoint, *sets)
    try:
        yield p
    finally:
        p.close()


class Collector:
    """Every sample of a key, decoded, with its arrival time."""

    def __init__(self, bus: Bus, key: str, cls: type) -> None:
        self.cls = cls
        self.items: list[tuple[int, int, object]] = []  # (monotonic ns, wall ns, message)
        self._lock = threading.Lock()
        bus.subscribe(key, self._on)

    def _on(self, r: Received) -> None:
        msg = decode(r.payload, self.cls)
        with self._lock:
            self.items.append((r.recv_ns, time.time_ns(), msg))

    def snapshot(self) -> list[tuple[int, int, object]]:
        with self._lock:
            return list(self.items)

    def __len__(self) -> int:
        return len(self.items)


@contextmanager
def robot_state_publisher(bus: Bus, rate_hz: float = 100.0) -> Iterator[None]:
    """A valid RobotState with a fixed end effector, at ``rate_hz``, in a thread."""
    stop = threading.Event()
    pub = bus.publisher(KEYS.robot_state)

    def run() -> None:
        seq = 0
        while not stop.is_set():
            pub.put(encode(RobotState(make_header(seq), np.zeros(7), np.zeros(7), EE, "moving",
                                      last_command_stamp_ns=time.time_ns())))  # a commanded arm
            seq += 1
            stop.wait(1.0 / rate_hz)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join(5)


def stop_with_sigterm(p: Perception) -> float:
    t0 = time.monotonic()
    p.proc.send_signal(signal.SIGTERM)
    rc = p.proc.wait(timeout=10)
    elapsed = time.monotonic() - t0
    assert rc == 0, p.output()
    return elapsed


def test_sim_person_chases_the_published_end_effector(router):
    with client(router.endpoint, CELL) as bus:
        parts = Collector(bus, KEYS.body_parts, BodyParts)
        status = Collector(bus, KEYS.perception_status, PerceptionStatus)
        with robot_state_publisher(bus), perception(router.endpoint, "scenario=hard", "status_hz=2") as p:
            assert wait_until(lambda: len(parts) > 0, 20), p.output()
            assert bus.alive_now(KEYS.liveliness("perception")) == {KEYS.liveliness("perception")}
            time.sleep(2.5)
            got = parts.snapshot()
            statuses = status.snapshot()
            elapsed = stop_with_sigterm(p)

    # ~60 Hz, none lost
    times = np.array([t for t, _, _ in got[5:]]) / 1e9
    rate = (len(times) - 1) / (times[-1] - times[0])
    intervals = np.diff(times)
    print(f"body_parts: {rate:.1f} Hz, interval median {np.median(intervals) * 1e3:.1f} ms, "
          f"p99 {np.percentile(intervals, 99) * 1e3:.1f} ms; SIGTERM -> exit in {elapsed * 1e3:.0f} ms")
    assert 55.0 <= rate <= 65.0
    seqs = [m.header.seq for _, _, m in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))

    msgs = [m for _, _, m in got]
    for m in msgs:
        assert m.names == ["red", "blue", "green"]
        assert m.priorities.tolist() == [0, 1, 2]
        assert m.header.frame == "base"
    # Stamped at capture (now), so a subscriber sees a fresh message.
    latency = [(wall - m.header.stamp_ns) / 1e9 for _, wall, m in got]
    assert 0 <= np.median(latency) < 0.05
    # Approaching the published end effector at up to vmax = 0.15 m/s.
    d_first = np.linalg.norm(msgs[0].positions - EE, axis=1)
    d_last = np.linalg.norm(msgs[-1].positions - EE, axis=1)
    assert (d_last < d_first - 0.1).all(), (d_first, d_last)
    speeds = np.linalg.norm(np.array([m.velocities for m in msgs]), axis=2)
    assert speeds.max() <= 0.15 + 1e-9
    towards = np.einsum("ij,ij->i", msgs[len(msgs) // 2].velocities, EE - msgs[len(msgs) // 2].positions)
    assert (towards > 0).all()

    # Status: at start, then at status_hz.
    assert len(statuses) >= 3
    last = statuses[-1][2]
    assert last.source == "sim" and not last.stale and last.people == 1 and last.bad_frames == 0
    # The status's rate is measured over a short window: a late frame and its catch-up move it
    # by 10 % and more on a loaded machine (66.8 seen in CI); the whole run's rate is checked above.
    assert 45.0 <= last.fps <= 75.0
    assert "scenario hard" in last.detail
    assert elapsed < 3.0


def test_replay_republishes_a_recording_with_its_timing(router, tmp_path):
    n, spacing_ms = 12, 40  # not a multiple of the 16.7 ms cycle: arrivals quantised to it
    path = tmp_path / "person.mcap"
    base = time.time_ns() - 3600 * 10**9  # an hour-old recording
    sent = []
    with RecordingWriter(path, CELL) as rec:
        for i in range(n):
            msg = BodyParts(
                header=make_header(100 + i, stamp_ns=base + i * spacing_ms * 10**6 - 5 * 10**6),
                names=["head", "right_hand"],
                track_ids=np.array([3, 3]),
                positions=np.array([[0.6, 0.01 * i, 0.9], [0.5, -0.2, 0.4 + 0.01 * i]]),
                velocities=np.array([[0.0, 0.2, 0.0], [0.0, 0.0, 0.2]]),
                radii=np.array([0.12, 0.08]),
                priorities=np.array([0, 1]),
                ages_s=np.array([0.0, 0.033]),
                confidences=np.array([0.95, 0.7]),
            )
            sent.append(msg)
            rec.write(KEYS.body_parts, encode(msg), recv_ns=base + i * spacing_ms * 10**6)
            rec.write(KEYS.robot_state, encode(RobotState(make_header(i), np.zeros(7), np.zeros(7), EE, "moving")),
                      recv_ns=base + i * spacing_ms * 10**6 + 1)

    with client(router.endpoint, CELL) as bus:
        parts = Collector(bus, KEYS.body_parts, BodyParts)
        status = Collector(bus, KEYS.perception_status, PerceptionStatus)
        with perception(router.endpoint, "source=replay", f"replay_path={path}", "status_hz=4") as p:
            assert wait_until(lambda: len(parts) >= n, 20), (len(parts), p.output())
            # it then stops publishing and reports itself stale
            assert wait_until(lambda: any(s.stale and "finished" in s.detail for _, _, s in status.snapshot()), 5)
            time.sleep(0.2)
            got = parts.snapshot()
            stop_with_sigterm(p)

    assert len(got) == n  # nothing after the end (no loop)
    msgs = [m for _, _, m in got]
    for m, ref in zip(msgs, sent):
        np.testing.assert_array_equal(m.positions, ref.positions)
        np.testing.assert_array_equal(m.velocities, ref.velocities)
        np.testing.assert_array_equal(m.ages_s, ref.ages_s)
        assert m.names == ref.names and m.track_ids.tolist() == [3, 3]
    assert [m.header.seq for m in msgs] == list(range(n))  # the service's own sequence
    # re-stamped at playback: fresh, not an hour old
    assert all(0 <= (wall - m.header.stamp_ns) / 1e9 < 0.1 for _, wall, m in got)
    recv = np.array([t for t, _, _ in got]) / 1e6
    gaps = np.diff(recv)
    span = recv[-1] - recv[0]
    print(f"replay gaps (ms): median {np.median(gaps):.1f}, min {gaps.min():.1f}, max {gaps.max():.1f}; "
          f"span {span:.0f} ms (recorded {(n - 1) * spacing_ms} ms)")
    assert abs(span - (n - 1) * spacing_ms) < 25  # 60 Hz cycle: +- one period at each end
    assert np.all(np.abs(gaps - spacing_ms) < 25)
    stamps = np.array([m.header.stamp_ns for m in msgs]) / 1e6
    assert abs((stamps[-1] - stamps[0]) - (n - 1) * spacing_ms) < 25


def test_bad_recording_fails_before_connecting(tmp_path):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"definitely not msgpack recording data")
    # Nobody listens on this endpoint: the service must fail on the file, not wait for a router.
    with perception("tcp/127.0.0.1:9", "source=replay", f"replay_path={garbage}") as p:
        rc = p.proc.wait(timeout=20)
        assert rc == 2, p.output()
        assert "not an hcbf recording" in p.output()
