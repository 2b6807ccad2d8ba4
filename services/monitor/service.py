"""The monitor service: everything of one cell, shown in rerun, never in the way of control.

Wiring::

    input    hcbf/<cell>/**        every sample of the cell (Keys.all), read-only
    ingest   subscriber callback   count it, decimate robot states to state_hz, enqueue
                                   (key, payload, wall time) into a DropOldestQueue
    worker   one thread            decode + validate (shared.wire), CellLogger (rerun_log):
                                   3D scene at scene_hz, time series in columns every
                                   flush_interval_s, rates / bad messages / backlog every
                                   stats_interval_s
    output   rerun sinks           --save FILE.rrd, --spawn (viewer here), --connect URL

Why it cannot slow the control path: it publishes nothing; the callback does no decoding
and no logging (a dict increment, a time stamp, a lock-protected append; measured in the
``callback_us`` stats); when the worker falls behind the queue drops its oldest samples
(``dropped``, also logged to ``timeseries/monitor/dropped``) instead of growing or pushing
back on Zenoh; the 1 kHz robot state is decimated before the queue; and the whole process
runs at the lowest CPU priority (``sched_idle``: Linux SCHED_IDLE, plus ``nice`` 10), so on a
shared machine the safety filter wins the CPU and the monitor drops instead. Publishers use congestion control DROP
(``shared.bus``), so even a stalled monitor session cannot block them.

At exit (SIGINT/SIGTERM) the subscription is closed first, the worker drains what is queued
(bounded by ``drain_timeout_s``), the recording is flushed and closed, and the counters are
written to ``stats_json`` if set.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import threading
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any


from services.monitor.config import MonitorConfig
from services.monitor.queue import DropOldestQueue
from shared.bus import Bus, Received
from shared.cli_support import ArgumentParser, add_log_level_argument
from shared.config import add_config_arguments
from shared.jsonio import json_safe
from shared.service import Service
from shared.summary import sample_summary
from shared.wire import Keys

log = logging.getLogger("hcbf")

__all__ = ["MonitorPipeline", "MonitorService", "add_monitor_arguments", "expand_save_path"]


def expand_save_path(path: str, now: float | None = None) -> str:
    """``{time}`` -> UTC time stamp (``20250102T030405Z``), so restarts never overwrite."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if now is None else now))
    return path.replace("{time}", stamp)


def lower_priority(sched_idle: bool, nice: int) -> str:
    """SCHED_IDLE and/or a nice increment for this thread and the threads it starts later."""
    done = []
    if sched_idle and hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            done.append("SCHED_IDLE")
        except OSError as exc:  # pragma: no cover - refused by the kernel / container
            log.warning("monitor: cannot switch to SCHED_IDLE: %s", exc)
    if nice > 0 and hasattr(os, "nice"):
        try:
            os.nice(nice)
            done.append(f"nice +{nice}")
        except OSError as exc:  # pragma: no cover
            log.warning("monitor: cannot lower priority: %s", exc)
    return ", ".join(done)


class MonitorPipeline:
    """Ingest (subscriber callback) -> bounded queue -> worker thread -> rerun logger.

    ``logger`` is a :class:`services.monitor.rerun_log.CellLogger` (or anything with its methods);
    the pipeline owns it from :meth:`start` on and closes it in :meth:`stop`.
    """

    def __init__(
        self,
        keys: Keys,
        logger: Any,
        *,
        queue_size: int = 4096,
        state_hz: float = 50.0,
        flush_interval_s: float = 0.5,
        stats_interval_s: float = 1.0,
        batch_interval_s: float = 0.02,
    ) -> None:
        from services.monitor.dispatch import WireLogger, stream_name

        self.keys = keys
        self.logger = logger
        self.wire = WireLogger(logger, keys)
        self.queue: DropOldestQueue[tuple[str, bytes, int]] = DropOldestQueue(queue_size)
        self.state_period_ns = int(1e9 / state_hz)
        self.flush_interval_s = float(flush_interval_s)
        self.stats_interval_s = float(stats_interval_s)
        self.batch_interval_s = float(batch_interval_s)
        self._names = {key: stream_name(keys, key) for key in keys.message_types}
        self._stream_name = stream_name
        self._state_key = keys.robot_state
        self._last_state_ns: int | None = None
        self._lock = threading.Lock()
        self.received: Counter[str] = Counter()
        self.decimated = 0
        self.processed = 0
        self.worker_errors = 0
        self.callback_ns: deque[int] = deque(maxlen=20000)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_rates: tuple[float, Counter[str]] | None = None
        self._reported_dropped = 0
        self.started_wall_ns = time.time_ns()
        self.abandoned_at_exit = 0

    # ----------------------------------------------------------------- ingest (callback)
    def ingest(self, sample: Received) -> None:
        """Subscriber callback: count, decimate robot states, enqueue. Nothing else."""
        t0 = time.perf_counter_ns()
        wall = time.time_ns()
        key = sample.key
        name = self._names.get(key)
        if name is None:
            name = self._stream_name(self.keys, key)
        with self._lock:
            self.received[name] += 1
            if key == self._state_key:
                last = self._last_state_ns
                if last is not None and 0 <= sample.recv_ns - last < self.state_period_ns:
                    self.decimated += 1
                    self.callback_ns.append(time.perf_counter_ns() - t0)
                    return
                self._last_state_ns = sample.recv_ns
        self.queue.put((key, sample.payload, wall), name)
        self.callback_ns.append(time.perf_counter_ns() - t0)

    # ------------------------------------------------------------------------- worker
    def start(self) -> None:
        self._last_rates = (time.monotonic(), Counter())
        self._thread = threading.Thread(target=self._work, name="hcbf-monitor-worker", daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _work(self) -> None:
        now = time.monotonic()
        next_flush = now + self.flush_interval_s
        next_stats = now + self.stats_interval_s
        errors_logged = 0
        while True:
            # Work in batches at most every batch_interval_s: one wake-up per batch, not per
            # sample (a wake-up per sample costs more CPU than logging it, GIL hand-overs).
            batch = self.queue.get_batch(1024, timeout=0.1)
            for key, payload, wall in batch:
                try:
                    self.wire.handle(key, payload, wall)
                except Exception:  # a logging error must not end the monitor
                    self.worker_errors += 1
                    if errors_logged < 3:
                        errors_logged += 1
                        log.exception("monitor: logging %s failed", key)
                self.processed += 1
            now = time.monotonic()
            try:
                if now >= next_stats:
                    next_stats = now + self.stats_interval_s
                    self._log_stats()
                if now >= next_flush:
                    next_flush = now + self.flush_interval_s
                    self.logger.flush()
            except Exception:
                self.worker_errors += 1
                if errors_logged < 3:
                    errors_logged += 1
                    log.exception("monitor: flushing the recording failed")
            if self._stop.is_set() and (not len(self.queue) or time.monotonic() > self._drain_deadline):
                break
            if len(batch) < 1024:
                self._stop.wait(self.batch_interval_s)

    def _log_stats(self) -> None:
        wall = time.time_ns()
        now = time.monotonic()
        with self._lock:
            counts = Counter(self.received)
        if self._last_rates is not None:
            t_prev, prev = self._last_rates
            dt = now - t_prev
            if dt > 0:
                self.logger.rates(wall, {k: (v - prev.get(k, 0)) / dt for k, v in counts.items()})
        self._last_rates = (now, counts)
        if self.wire.bad:
            self.logger.bad_messages(wall, dict(self.wire.bad), "monitor")
        dropped = self.queue.dropped
        self.logger.monitor_backlog(wall, dropped=dropped, queued=len(self.queue))
        if dropped > self._reported_dropped:
            msg = (
                f"monitor fell behind: dropped {dropped - self._reported_dropped} samples "
                f"({dropped} so far, {dict(self.queue.dropped_by)})"
            )
            self.logger.text("log/monitor", wall, msg, "WARN", dedupe=False)
            log.warning("%s", msg)
            self._reported_dropped = dropped

    def stop(self, drain_timeout_s: float = 5.0) -> None:
        """Drain the queue (bounded), stop the worker, flush and close the logger."""
        self._drain_deadline = time.monotonic() + drain_timeout_s
        self._stop.set()
        self.queue.wake()
        if self._thread is not None:
            self._thread.join(drain_timeout_s + 5.0)
            if self._thread.is_alive():
                log.error("monitor: worker did not stop; closing the recording anyway")
        self.abandoned_at_exit = len(self.queue)
        if self._thread is not None and self._thread.is_alive():
            return  # the worker still owns the logger: leave the file to rerun's own shutdown
        try:
            self._log_stats()
        except Exception:
            log.exception("monitor: final stats failed")
        self.logger.close()

    _drain_deadline = math.inf

    # -------------------------------------------------------------------------- stats
    def stats(self) -> dict[str, Any]:
        with self._lock:
            received = dict(self.received)
            decimated = self.decimated
            callback = list(self.callback_ns)
        return {
            "received": received,
            "received_total": int(sum(received.values())),
            "decimated_robot_state": decimated,
            "queued": self.queue.put_count,
            "dropped": self.queue.dropped,
            "dropped_by": dict(self.queue.dropped_by),
            "queue_high_water": self.queue.high_water,
            "queue_size": self.queue.maxsize,
            "processed": self.processed,
            "abandoned_at_exit": self.abandoned_at_exit,
            "logged": dict(self.wire.handled),
            "bad": dict(self.wire.bad),
            "worker_errors": self.worker_errors,
            "scene_frames": dict(getattr(self.logger, "scene_frames", {})),
            "samples": int(getattr(self.logger, "samples", 0)),
            "latency_ms": sample_summary(self.wire.latency_ms),
            "callback_us": {k: (v / 1000 if k != "samples" else v) for k, v in sample_summary(callback).items()},
        }


# ------------------------------------------------------------------------------ service


class _SetItem(argparse.Action):
    """An option that becomes a ``--set key=value`` override (so the config stays the source)."""

    def __init__(self, option_strings, dest, key: str, fmt=str, **kwargs):  # noqa: ANN001
        self.key = key
        self.fmt = fmt
        super().__init__(option_strings, dest="set", **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):  # noqa: ANN001
        items = list(getattr(namespace, "set", None) or [])
        value = self.const if self.nargs == 0 else values
        items.append(f"{self.key}={self.fmt(value)}")
        setattr(namespace, "set", items)


def add_monitor_arguments(parser: argparse.ArgumentParser) -> None:
    """The monitor's options (``python -m services.monitor`` and ``hcbf monitor``)."""
    add_config_arguments(parser)
    add_log_level_argument(parser, default="INFO")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging (same as --log-level DEBUG)")
    parser.add_argument("--save", metavar="FILE.rrd", action=_SetItem, key="save",
                        help="write the recording to this .rrd file ('{time}' -> UTC start time)")
    parser.add_argument("--spawn", nargs=0, const="true", action=_SetItem, key="spawn",
                        help="spawn a rerun viewer on this machine and stream to it")
    parser.add_argument("--connect", metavar="URL", action=_SetItem, key="viewer",
                        help="stream to a running viewer, e.g. rerun+http://10.0.0.7:9876/proxy")
    parser.add_argument("--router", metavar="ENDPOINT", action=_SetItem, key="bus.connect",
                        fmt=lambda ep: json.dumps([ep]), help="Zenoh router to join (bus.connect)")
    parser.add_argument("--cell", metavar="CELL", action=_SetItem, key="bus.cell", help="cell to watch (bus.cell)")


def monitor_argv(args: argparse.Namespace) -> list[str]:
    """Arguments parsed by :func:`add_monitor_arguments`, back as an argument list."""
    argv: list[str] = []
    if getattr(args, "config", None):
        argv += ["--config", args.config]
    for item in getattr(args, "set", None) or []:
        argv += ["--set", item]
    if getattr(args, "print_config", False):
        argv.append("--print-config")
    if getattr(args, "verbose", False):
        argv.append("-v")
    if getattr(args, "log_level", None):
        argv += ["--log-level", args.log_level]
    return argv


class MonitorService(Service):
    """Monitor: shows one cell in rerun (robot, person, commands, safety, bus health)."""

    name = "monitor"
    config_class = MonitorConfig

    def __init__(self, config: MonitorConfig, stop_event: threading.Event | None = None, *,
                 stream: Any = None) -> None:
        super().__init__(config, stop_event)
        from services.monitor.rerun_log import CellLogger, open_stream

        if stream is None and not config.has_sink():
            raise ValueError("no sink: give --save FILE.rrd, --spawn or --connect URL (config: save, spawn, viewer)")
        self.priority = lower_priority(config.sched_idle, config.nice) or "normal"
        self.save_path = expand_save_path(config.save) if config.save else ""
        self.stream = stream if stream is not None else open_stream(
            save=self.save_path or None,
            spawn=config.spawn,
            viewer=config.viewer or None,
            spawn_port=config.spawn_port,
            recording_id=f"hcbf-monitor-{config.bus.cell}-{time.time_ns()}",
        )
        from shared.robot.model import RobotModel

        self.logger = CellLogger(
            self.stream, model=RobotModel(geometry=config.geometry), time_kind="timestamp",
            scene_hz=config.scene_hz, epsilon=config.epsilon, h_safe=config.h_safe,
        )
        self.pipeline = MonitorPipeline(
            self.keys,
            self.logger,
            queue_size=config.queue_size,
            state_hz=config.state_hz,
            flush_interval_s=config.flush_interval_s,
            stats_interval_s=config.stats_interval_s,
        )
        self._sub = None
        self._started = False

    @property
    def period_s(self) -> float:
        return 1.0 / float(self.config.rate_hz)

    def setup(self, bus: Bus, keys: Keys) -> None:
        self.pipeline.start()
        self._started = True
        self._sub = bus.subscribe(keys.all, self.pipeline.ingest)
        sinks = ", ".join(
            s for s in (self.save_path and f"file {self.save_path}", self.config.spawn and "spawned viewer",
                        self.config.viewer and f"viewer {self.config.viewer}") if s
        )
        log.info("monitor: watching %s -> %s (CPU priority: %s)", keys.all, sinks or "stream", self.priority)

    def tick(self, now_ns: int) -> None:
        if self._started and not self.pipeline.alive:
            log.error("monitor: worker thread ended; nothing is being logged")
            self.stop_event.set()

    def teardown(self) -> None:
        if self._sub is not None:
            self._sub.close()  # no new samples while draining
        if self._started:
            self.pipeline.stop()
        stats = self.pipeline.stats()
        log.info(
            "monitor: received %d samples, %d robot states decimated, %d queued, %d dropped, %d logged, %d bad",
            stats["received_total"], stats["decimated_robot_state"], stats["queued"], stats["dropped"],
            sum(stats["logged"].values()), sum(stats["bad"].values()),
        )
        if self.config.stats_json:
            path = Path(self.config.stats_json)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(path.suffix + ".tmp")
            tmp.write_text(json.dumps(json_safe(stats), indent=1))
            os.replace(tmp, path)

    @classmethod
    def build_parser(cls) -> argparse.ArgumentParser:
        parser = ArgumentParser(prog=f"hcbf {cls.name}", description=(cls.__doc__ or "").splitlines()[0])
        add_monitor_arguments(parser)
        return parser

