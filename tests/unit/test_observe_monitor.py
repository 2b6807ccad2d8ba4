"""The monitor's ingest path: bounded drop-oldest queue, decimation, a worker that may lag.

The subscriber callback (``MonitorPipeline.ingest``) is driven directly here at 1 kHz, as
zenoh would call it, against the real logger (headless, to a file) and against a
deliberately slow one: the callback must stay cheap and never wait for the worker, and a
worker that falls behind must drop (oldest first, counted), not queue without bound.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from services.monitor.config import MonitorConfig
from services.monitor.queue import DropOldestQueue
from services.monitor.rerun_log import CellLogger, open_stream
from services.monitor.service import MonitorPipeline, MonitorService, expand_save_path
from shared.bus import Received
from shared.config import ConfigError, load_config
from shared.wire import (
    BodyParts,
    JointVelocityCommand,
    Keys,
    RobotState,
    SafetyStatus,
    encode,
    make_header,
)

pytestmark = pytest.mark.timeout(60)

KEYS = Keys("mon")


def state_payload(seq: int) -> bytes:
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]) + 1e-4 * seq
    return encode(RobotState(make_header(seq), q, np.zeros(7), np.array([0.4, 0.0, 0.4]), "moving"))


def parts_payload(seq: int) -> bytes:
    return encode(
        BodyParts(
            make_header(seq), ["head", "right_hand"], np.array([0, 0]), np.array([[0.7, 0.2, 0.5], [0.5, -0.3, 0.4]]),
            np.zeros((2, 3)), np.array([0.1, 0.05]), np.array([0, 1]), np.zeros(2), np.ones(2),
        )
    )


def command_payload(seq: int, source: str, parts_stamp: int = 0) -> bytes:
    return encode(
        JointVelocityCommand(make_header(seq), np.full(7, 0.01), source, "ok" if source == "safety" else "",
                             body_parts_stamp_ns=parts_stamp)
    )


def status_payload(seq: int) -> bytes:
    return encode(SafetyStatus(make_header(seq), "hcbf", "relaxed", deltas={1: 0.1}, min_h={"head": 0.2}, solve_us=80.0))


class Feeder:
    """Calls ``ingest`` like zenoh: robot state at 1 kHz plus the other streams at their rates."""

    def __init__(self, pipeline: MonitorPipeline) -> None:
        self.pipeline = pipeline
        self.count = 0

    def run(self, seconds: float, state_hz: float = 1000.0) -> None:
        period = 1.0 / state_hz
        t0 = time.monotonic()
        i = 0
        payloads = [state_payload(k) for k in range(50)]
        parts = parts_payload(0)
        while (now := time.monotonic()) - t0 < seconds:
            due = t0 + i * period
            if due > now:
                time.sleep(due - now)
            ns = time.monotonic_ns()
            self.pipeline.ingest(Received(KEYS.robot_state, payloads[i % 50], ns, i))
            if i % 17 == 0:
                self.pipeline.ingest(Received(KEYS.body_parts, parts, ns, i))
            if i % 4 == 0:
                self.pipeline.ingest(Received(KEYS.qdot_safe, command_payload(i, "safety", 1 + i // 17), ns, i))
            if i % 10 == 0:
                self.pipeline.ingest(Received(KEYS.qdot_perf, command_payload(i, "controller"), ns, i))
            if i % 50 == 0:
                self.pipeline.ingest(Received(KEYS.safety_status, status_payload(i), ns, i))
            self.count += 1
            i += 1


def test_drop_oldest_queue_counts_what_it_drops():
    q: DropOldestQueue[int] = DropOldestQueue(3)
    for i in range(5):
        q.put(i, "a" if i < 2 else "b")
    assert len(q) == 3 and q.dropped == 2 and q.dropped_by == {"a": 2}
    assert q.get_batch(10, timeout=0) == [2, 3, 4]
    assert q.put_count == 5 and q.high_water == 3
    t0 = time.monotonic()
    assert q.get_batch(10, timeout=0.05) == []
    assert time.monotonic() - t0 >= 0.04
    # a waiting consumer wakes at once on a put
    got: list[list[int]] = []
    th = threading.Thread(target=lambda: got.append(q.get_batch(10, timeout=5.0)))
    th.start()
    time.sleep(0.05)
    q.put(7)
    th.join(2.0)
    assert got == [[7]]
    with pytest.raises(ValueError):
        DropOldestQueue(0)


def test_pipeline_keeps_up_with_1khz_state_and_decimates(tmp_path):
    logger = CellLogger(open_stream(save=tmp_path / "m.rrd"), time_kind="timestamp", scene_hz=20.0)
    pipe = MonitorPipeline(KEYS, logger, queue_size=4096, state_hz=50.0, flush_interval_s=0.2, stats_interval_s=0.5)
    pipe.start()
    feeder = Feeder(pipe)
    feeder.run(2.0)
    pipe.stop()
    st = pipe.stats()
    assert st["received"]["robot_state"] == feeder.count >= 1500  # the feeder itself stays near 1 kHz
    assert st["dropped"] == 0 and st["worker_errors"] == 0 and st["bad"] == {}
    assert st["processed"] == st["queued"] == st["received_total"] - st["decimated_robot_state"]
    # robot states reach the worker at ~state_hz, not 1 kHz
    assert 80 <= st["logged"]["robot_state"] <= 110
    assert st["logged"]["qdot_safe"] == st["received"]["qdot_safe"]
    assert st["latency_ms"]["samples"] > 0
    # the callback only counts and enqueues
    assert st["callback_us"]["median"] < 50, st["callback_us"]
    assert st["queue_high_water"] < 200


class SlowLogger:
    """A logger that takes 5 ms per robot state (a stalled viewer connection, a slow disk)."""

    def __init__(self) -> None:
        self.states = 0
        self.scene_frames = {}
        self.samples = 0

    def robot_state(self, *a, **k):
        self.states += 1
        time.sleep(0.005)

    def __getattr__(self, name):  # every other logger method: a no-op
        return lambda *a, **k: None


def test_pipeline_drops_oldest_with_a_counter_when_the_worker_lags():
    logger = SlowLogger()
    pipe = MonitorPipeline(KEYS, logger, queue_size=32, state_hz=10000.0, flush_interval_s=0.1, stats_interval_s=0.2)
    pipe.start()
    feeder = Feeder(pipe)
    t0 = time.perf_counter()
    feeder.run(1.0)
    feed_s = time.perf_counter() - t0
    pipe.stop(drain_timeout_s=0.5)
    st = pipe.stats()
    assert st["dropped"] > 100, st  # ~1 kHz in, ~200/s out
    assert st["dropped_by"]["robot_state"] > 0
    assert st["queued"] == st["processed"] + st["dropped"] + st["abandoned_at_exit"]
    assert st["queue_high_water"] <= 32
    assert logger.states < feeder.count
    # the producer never waited for the slow worker
    assert feed_s < 1.3
    assert st["callback_us"]["p99"] < 1000, st["callback_us"]


def test_monitor_service_needs_a_sink_and_expands_time(tmp_path):
    cfg = load_config(MonitorConfig, overrides=["nice=0", "sched_idle=false"])
    with pytest.raises(ValueError, match="no sink"):
        MonitorService(cfg)
    assert expand_save_path("out/m-{time}.rrd", now=0.0) == "out/m-19700101T000000Z.rrd"
    cfg = load_config(MonitorConfig, overrides=["nice=0", "sched_idle=false", f"save={tmp_path}/x-{{time}}.rrd", "bus.cell=c2"])
    svc = MonitorService(cfg)
    assert svc.save_path.startswith(str(tmp_path / "x-")) and svc.keys.cell == "c2"
    svc.logger.close()
    with pytest.raises(ConfigError, match="viewer"):
        load_config(MonitorConfig, overrides=["viewer=http://x"])
    with pytest.raises(ConfigError, match="queue_size"):
        load_config(MonitorConfig, overrides=["queue_size=1"])
