"""The monitor service as a process on a loopback router, under a 1 kHz robot-state stream.

A publisher process sends ``RobotState`` at 1 kHz into cell ``mon``; an echo process answers
pings on a key outside the cell (standing in for the control path: a message from one
service to another through the router). The ping round trip is measured without and with
``hcbf monitor --save`` running; the monitor must keep up (or drop, counted), write a
readable recording, stop cleanly on SIGTERM, and not delay the round trip.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from shared.bus import Bus
from shared.wire import Keys
from support import REPO, client, readline_within

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

CELL = "mon"

PUBLISHER = textwrap.dedent(
    """
    import json, sys, threading, time
    import numpy as np
    from shared.bus import Bus, install_signal_handlers
    from shared.config import BusConfig
    from shared.wire import Keys, RobotState, encode, make_header
    stop = threading.Event(); install_signal_handlers(stop)
    keys = Keys(sys.argv[2])
    with Bus(BusConfig(connect=[sys.argv[1]], cell=sys.argv[2]), stop_event=stop) as bus:
        pub = bus.publisher(keys.robot_state)
        q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
        print("publishing", flush=True)
        n, late, put_max = 0, 0, 0
        t0 = time.monotonic()
        while not stop.is_set():
            due = t0 + n * 1e-3
            d = due - time.monotonic()
            if d > 0:
                time.sleep(d)
            elif d < -5e-3:
                late += 1
            q = q0 + 0.2 * np.sin(n * 1e-3 + np.arange(7))
            payload = encode(RobotState(make_header(n), q, np.zeros(7), np.array([0.4, 0.0, 0.4]), "moving"))
            p0 = time.perf_counter_ns()
            pub.put(payload)
            put_max = max(put_max, time.perf_counter_ns() - p0)
            n += 1
        print(json.dumps({"published": n, "late": late, "rate": n / (time.monotonic() - t0),
                          "put_max_us": put_max / 1e3}), flush=True)
    """
)

ECHO = textwrap.dedent(
    """
    import sys, threading
    from shared.bus import Bus, install_signal_handlers
    from shared.config import BusConfig
    stop = threading.Event(); install_signal_handlers(stop)
    with Bus(BusConfig(connect=[sys.argv[1]]), stop_event=stop) as bus:
        pong = bus.publisher("probe/pong", express=True)
        bus.subscribe("probe/ping", lambda r: pong.put(r.payload))
        print("echo ready", flush=True)
        stop.wait()
    """
)


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=open(log, "wb"), text=True,
        start_new_session=True,
    )


def _wait_line(proc: subprocess.Popen, text: str, timeout: float) -> None:
    line = readline_within(proc, timeout)
    assert text in line, f"expected {text!r}, got {line!r} (exit {proc.poll()})"


def _stop(proc: subprocess.Popen, timeout: float = 15.0) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate(timeout=5)
    return proc.returncode, out or ""


def _ping(bus: Bus, seconds: float, hz: float = 100.0) -> np.ndarray:
    """Round trips (ms) through the router and the echo process."""
    got = threading.Event()
    box: dict[str, int] = {}

    def on_pong(r) -> None:
        box["t"] = time.perf_counter_ns()
        got.set()

    sub = bus.subscribe("probe/pong", on_pong)
    pub = bus.publisher("probe/ping", express=True)
    rtts = []
    try:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            got.clear()
            t0 = time.perf_counter_ns()
            pub.put(b"x" * 64)
            if got.wait(0.5):
                rtts.append((box["t"] - t0) / 1e6)
            time.sleep(1.0 / hz)
    finally:
        sub.close()
        pub.close()
    return np.array(rtts)


def test_monitor_keeps_up_with_1khz_state_without_delaying_others(router, tmp_path):
    ep = router.endpoint
    procs: list[subprocess.Popen] = []
    rrd = tmp_path / "monitor.rrd"
    stats_path = tmp_path / "monitor.json"
    try:
        echo = _start(["-c", ECHO, ep], tmp_path / "echo.log")
        procs.append(echo)
        pub = _start(["-c", PUBLISHER, ep, CELL], tmp_path / "pub.log")
        procs.append(pub)
        _wait_line(echo, "echo ready", 30)
        _wait_line(pub, "publishing", 30)
        with client(ep, CELL, connect_timeout_ms=10000) as bus:
            _ping(bus, 0.5)  # warm up
            before = _ping(bus, 3.0)
            monitor = _start(
                ["-m", "hcbf.cli", "monitor", "--router", ep, "--cell", CELL, "--save", str(rrd),
                 "--set", f"stats_json={stats_path}"],
                tmp_path / "monitor.log",
            )
            procs.append(monitor)
            watch = bus.watch_liveliness(Keys(CELL).liveliness("monitor"))
            assert watch.wait_for(Keys(CELL).liveliness("monitor"), timeout=45), (tmp_path / "monitor.log").read_text()
            time.sleep(1.0)
            during = _ping(bus, 3.0)
            health = subprocess.run(
                [sys.executable, "-m", "hcbf.cli", "health", "--service", "monitor", "--cell", CELL, "--connect", ep],
                cwd=REPO, capture_output=True, text=True, timeout=30,
            )
            assert health.returncode == 0, health.stderr  # the compose healthcheck of the monitor
        code, _ = _stop(monitor)
        assert code == 0, (tmp_path / "monitor.log").read_text()
        pub_code, pub_out = _stop(pub)
        assert pub_code == 0
        published = json.loads(pub_out.strip().splitlines()[-1])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(5)

    stats = json.loads(stats_path.read_text())
    print("\npublisher", published)
    print("monitor", {k: stats[k] for k in ("received", "decimated_robot_state", "queued", "dropped", "processed",
                                            "queue_high_water", "callback_us", "scene_frames")})
    print(f"ping rtt ms: without monitor p50 {np.median(before):.2f} p99 {np.percentile(before, 99):.2f}; "
          f"with monitor p50 {np.median(during):.2f} p99 {np.percentile(during, 99):.2f}")
    assert published["rate"] > 900  # the stream really was 1 kHz

    # kept up: every state counted, decimated before the queue; or dropped with a counter
    assert stats["received"]["robot_state"] >= 3000
    assert stats["queued"] == stats["processed"] + stats["dropped"] + stats["abandoned_at_exit"]
    assert stats["dropped"] <= 0.05 * stats["queued"], stats
    assert stats["worker_errors"] == 0 and stats["bad"] == {}
    assert stats["logged"]["robot_state"] <= 60 * (stats["received"]["robot_state"] / 1000 + 2)

    # the recording: the robot at scene rate, the stream's rate as the monitor measured it
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    rate = []
    for ch in RrdReader(rrd).stream().to_chunks():
        if not ch.is_static:
            rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
        else:
            rows.setdefault(ch.entity_path, 0)
        if ch.entity_path == "/timeseries/rate_hz/robot_state" and not ch.is_static:
            rate += [v[0] for v in ch.to_record_batch().column("Scalars:scalars").to_pylist()]
    assert rows["/world/robot/links"] == stats["scene_frames"]["robot"] >= 40
    assert "/world/robot/urdf/fr3" in rows and "/timeseries/monitor/dropped" in rows
    assert rate and np.median(rate) > 800, rate

    # the other traffic was not delayed (generous bounds: 2 shared cores)
    assert len(before) > 100 and len(during) > 100
    assert np.median(during) <= 2.0 * np.median(before) + 1.0
