"""``hcbf record`` of a running stack, ``hcbf replay`` into a fresh router, ``hcbf report``.

The replayed samples must be the recorded ones (same keys, same bytes, same order) at the
recorded times (relative to the first one) within a tolerance; ``--speed``, ``--only``,
``--cell`` and ``--restamp`` are checked on a hand-made recording in-process; a replay that
would put a second publisher on a stream of a live service is refused.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hcbf.observe.record import ReplayConflict, replay
from hcbf.stack import Stack
from services.perception.sources.replay import load_recording_frames
from shared.bus import Bus
from shared.recording import RecordingWriter, read_recording
from shared.wire import BodyParts, Keys, RobotState, decode, encode, make_header
from support import REPO, client, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


class Capture:
    """Every sample of a key expression with its arrival time (perf counter, ns)."""

    def __init__(self, bus: Bus, key_expr: str) -> None:
        self.items: list[tuple[str, bytes, int]] = []
        self._lock = threading.Lock()
        self._sub = bus.subscribe(key_expr, self._on)

    def _on(self, r) -> None:
        t = time.perf_counter_ns()
        with self._lock:
            self.items.append((r.key, r.payload, t))

    def wait_for(self, n: int, timeout: float) -> list[tuple[str, bytes, int]]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and len(self.items) < n:
            time.sleep(0.02)
        time.sleep(0.1)  # nothing more should come
        with self._lock:
            return list(self.items)

    def close(self) -> None:
        self._sub.close()


def _bus(endpoint: str, cell: str = "cell0") -> Bus:
    return client(endpoint, cell, connect_timeout_ms=10000)


def _timing_errors_ms(recorded_ns: list[int], received_ns: list[int]) -> np.ndarray:
    """|replayed offset - recorded offset| per sample, after removing the constant delay."""
    rec = (np.array(recorded_ns) - recorded_ns[0]) / 1e6
    got = (np.array(received_ns) - received_ns[0]) / 1e6
    err = got - rec
    return np.abs(err - np.median(err))


def test_record_a_stack_run_and_replay_it_into_a_fresh_router(tmp_path, router_factory):
    cell = "rr"
    out = tmp_path / "run.mcap"
    with Stack("hard", cell=cell, workdir=tmp_path / "stack") as stack:
        with Bus(stack.bus_config()) as bus:  # secure stack: a monitor certificate
            safe = bus.latest(Keys(cell).qdot_safe)
            parts = bus.latest(Keys(cell).body_parts)
            wait_until(lambda: safe.count >= 5 and parts.count >= 5, 60, step=0.05)
            assert safe.count >= 5, "the stack never published qdot_safe"
        proc = subprocess.run(
            [sys.executable, "-m", "hcbf.cli", "record", "--out", str(out), "--cell", cell, "--connect",
             stack.endpoint, "--certs", str(stack.certs), "--duration", "3", "--quiet"],
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
    assert "wrote" in proc.stdout
    records = list(read_recording(out))
    keys = Keys(cell)
    seen = {r.key for r in records}
    assert {keys.body_parts, keys.qdot_perf, keys.qdot_safe, keys.safety_status, keys.robot_state} <= seen
    assert len(records) > 1500  # ~3 s of 250 + 250 + 100 + 60 + 20 Hz
    recv = [r.recv_ns for r in records]
    assert recv == sorted(recv) or np.min(np.diff(recv)) > -1e6
    for r in records[:50]:
        decode(r.payload, keys.message_type_for(r.key))  # exact wire payloads, valid
    # a finished MCAP file: one channel per key, the summary counts every message
    from mcap.reader import make_reader

    with open(out, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    assert sorted(c.topic for c in summary.channels.values()) == sorted(seen)
    assert summary.statistics.message_count == len(records)
    # the perception replay source reads the same file
    frames, bad = load_recording_frames(out)
    assert bad == 0 and len(frames) == sum(r.key == keys.body_parts for r in records)

    # replay everything into a fresh router; nothing else is running there
    router = router_factory()
    with _bus(router.endpoint, cell) as bus:
        capture = Capture(bus, keys.all)
        stats_path = tmp_path / "replay.json"
        t0 = time.monotonic()
        proc = subprocess.run(
            [sys.executable, "-m", "hcbf.cli", "replay", str(out), "--connect", router.endpoint, "--json",
             str(stats_path)],
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )
        wall = time.monotonic() - t0
        assert proc.returncode == 0, proc.stderr
        got = capture.wait_for(len(records), timeout=5)
        capture.close()
    stats = json.loads(stats_path.read_text())
    assert stats["total"] == len(records)
    assert len(got) == len(records), f"{len(got)} of {len(records)} replayed samples arrived"
    # same keys, same bytes, same order
    assert [(k, p) for k, p, _ in got] == [(r.key, r.payload) for r in records]
    # same timing
    err = _timing_errors_ms(recv, [t for _, _, t in got])
    span_rec = (recv[-1] - recv[0]) / 1e9
    span_got = (got[-1][2] - got[0][2]) / 1e9
    print(f"\nreplay of {len(records)} samples over {span_rec:.2f} s: timing error median {np.median(err):.2f} ms, "
          f"p95 {np.percentile(err, 95):.2f} ms, max {err.max():.2f} ms; span {span_got:.3f} s; "
          f"replay lateness {stats['lateness_ms']}; command wall time {wall:.1f} s")
    assert np.median(err) < 2.0
    assert np.percentile(err, 95) < 10.0
    assert abs(span_got - span_rec) < 0.02 * span_rec + 0.02

    # the report of the real run
    rep = subprocess.run([sys.executable, "-m", "hcbf.cli", "report", str(out), "--json", str(tmp_path / "r.json")],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert rep.returncode == 0, rep.stderr
    summary = json.loads((tmp_path / "r.json").read_text())
    assert {p["name"] for p in summary["body_parts"]} == {"red", "blue", "green"}
    assert summary["latency_ms"]["samples"] > 50
    assert "min distance per body part" in rep.stdout


def _synthetic(path: Path, cell: str, seconds: float = 1.0) -> list:
    keys = Keys(cell)
    t0 = time.time_ns() - 3_600 * 10**9  # recorded an hour ago
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    with RecordingWriter(path, cell) as w:
        for i in range(int(seconds * 100)):
            t = t0 + i * 10_000_000
            w.write(keys.robot_state, encode(RobotState(make_header(i, stamp_ns=t), q, np.zeros(7), np.zeros(3),
                                                         "moving", last_command_stamp_ns=t - 1000)), t + 500_000)
            if i % 2 == 0:
                w.write(keys.body_parts, encode(BodyParts(
                    make_header(i, stamp_ns=t), ["head"], np.array([0]), np.array([[0.8, 0.0, 0.5]]), np.zeros((1, 3)),
                    np.array([0.1]), np.array([0]), np.zeros(1), np.ones(1))), t + 700_000)
            if i % 10 == 0:
                w.write(keys.qdot_perf, b"\x00not-a-message", t + 800_000)  # replayed as recorded
    return list(read_recording(path))


def test_replay_speed_only_cell_and_restamp(tmp_path, router):
    path = tmp_path / "syn.mcap"
    records = _synthetic(path, "src")
    dst = Keys("dst")
    with _bus(router.endpoint, "dst") as bus:
        capture = Capture(bus, dst.all)
        stats = replay(bus, path, speed=2.0, only=["body_parts,robot_state"], cell="dst", restamp=True)
        got = capture.wait_for(stats.total, timeout=5)
        capture.close()
    kept = [r for r in records if not r.key.endswith("qdot_perf")]
    assert stats.published == {"robot_state": 100, "body_parts": 50} and stats.skipped == {"qdot_perf": 10}
    assert len(got) == len(kept)
    assert [k for k, _, _ in got] == [r.key.replace("hcbf/src/", "hcbf/dst/") for r in kept]
    # twice as fast
    span = (got[-1][2] - got[0][2]) / 1e9
    assert span == pytest.approx((kept[-1].recv_ns - kept[0].recv_ns) / 2e9, abs=0.03)
    err = _timing_errors_ms([r.recv_ns / 2 for r in kept], [t for _, _, t in got])
    assert np.percentile(err, 95) < 10.0
    # restamped: fresh (not an hour old), ages and provenance kept through the same map
    now = time.time_ns()
    for (key, payload, _), r in zip(got, kept):
        msg = decode(payload, dst.message_type_for(key))
        orig = decode(r.payload, type(msg))
        assert abs(now - msg.header.stamp_ns) < 5e9
        assert msg.header.seq == orig.header.seq
        if isinstance(msg, RobotState):
            assert msg.header.stamp_ns - msg.last_command_stamp_ns == pytest.approx(1000 / 2, abs=2)
            assert np.array_equal(msg.q, orig.q)


def test_replay_refuses_a_second_publisher_of_a_live_service(tmp_path, router):
    path = tmp_path / "syn.mcap"
    _synthetic(path, "live", seconds=0.1)
    with _bus(router.endpoint, "live") as bridge, _bus(router.endpoint, "live") as bus:
        bridge.declare_liveliness(Keys("live").liveliness("robot_bridge"))
        time.sleep(0.2)
        with pytest.raises(ReplayConflict, match="robot_state \\(robot_bridge\\)"):
            replay(bus, path)
        with pytest.raises(ReplayConflict):
            replay(bus, path, only=["robot_state"])
        assert replay(bus, path, only=["body_parts"]).published == {"body_parts": 5}
        assert replay(bus, path, force=True, speed=10).total == 10 + 5 + 1
    proc = subprocess.run([sys.executable, "-m", "hcbf.cli", "replay", str(tmp_path / "nope.mcap")],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "nope.mcap" in proc.stderr
