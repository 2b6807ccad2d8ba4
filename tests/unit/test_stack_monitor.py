"""StackMonitor's latency series stay paired while the transport thread keeps adding samples:
the pipeline benchmark resets and summarises them together (it had cleared and read the two
series one after the other, so their sample counts could differ by the samples in between)."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np

from hcbf.stack import StackMonitor
from shared.wire import JointVelocityCommand, encode, make_header


class _Bus:
    def subscribe(self, key, callback):
        return SimpleNamespace(undeclare=lambda: None, key=key, callback=callback)


def _command(seq: int, parts_stamp: int) -> SimpleNamespace:
    msg = JointVelocityCommand(header=make_header(seq), qdot=np.zeros(7), source="safety", status="ok",
                               body_parts_stamp_ns=parts_stamp)
    return SimpleNamespace(payload=encode(msg))


def test_reset_and_report_see_the_same_samples_in_both_series():
    monitor = StackMonitor(_Bus(), "t", distances=False)
    stop = threading.Event()

    def feed():
        seq = 0
        while not stop.is_set():
            seq += 1
            monitor._on_safe(_command(seq, time.time_ns() - 1_000_000))  # a new body-part stamp each

    thread = threading.Thread(target=feed, daemon=True)
    thread.start()
    try:
        for _ in range(200):
            monitor.reset_latency()
            latency, hops = monitor.latency_report()
            assert all(h["samples"] == latency["samples"] for h in hops.values())
    finally:
        stop.set()
        thread.join(timeout=5)
    assert monitor.counts["qdot_safe"] > 0


def test_without_distances_states_and_parts_are_only_counted():
    # The pipeline benchmark's observer: decoding them would only load the cores it measures.
    monitor = StackMonitor(_Bus(), "t", distances=False)
    for _ in range(3):
        monitor._on_state(SimpleNamespace(payload=b"not decoded"))
        monitor._on_parts(SimpleNamespace(payload=b"not decoded"))
    assert monitor.counts == {"robot_state": 3, "body_parts": 3}
    assert monitor.bad == 0 and monitor.last_state is None and monitor.last_parts is None


def _state_msg(stamp_ns: int, q0: float):
    from shared.wire import RobotState

    return RobotState(header=make_header(1, stamp_ns=stamp_ns), q=np.full(7, q0), dq=np.zeros(7), ee_position=np.zeros(3),
                      mode="moving")


def test_body_parts_are_measured_against_the_state_nearest_their_capture():
    # A lagging observer: the parts captured at t=100 ms arrive after the states up to 180 ms.
    monitor = StackMonitor(_Bus(), "t")
    assert monitor.state_at(0) is None
    for k in range(10):
        monitor._on_state(SimpleNamespace(payload=encode(_state_msg(k * 20_000_000, 0.01 * k))))
    assert monitor.state_at(100_000_000).q[0] == 0.05
    assert monitor.state_at(109_000_000).q[0] == 0.05 and monitor.state_at(111_000_000).q[0] == 0.06
    assert monitor.state_at(10**12).q[0] == 0.09 and monitor.state_at(-5).q[0] == 0.0  # beyond the ends
