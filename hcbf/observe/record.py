"""``hcbf record`` and ``hcbf replay``: a cell's bus traffic to a file and back, with its timing.

The file format is :mod:`shared.recording`: MCAP, one channel per key, ``log_time`` the
receive time, the exact wire payload as message data (a recording cut short by a crash is
read to its last complete chunk, with a warning), the same the perception ``replay`` source
reads.

Recording (:func:`record`): one subscriber on ``hcbf/<cell>/**``; every sample is written, in
the subscriber callback, with ``time.time_ns()`` at arrival. Nothing is validated: messages
that the current code would reject are kept as they were (a replay decodes them like any
subscriber). While waiting, the loop has the writer close and ``fsync`` its chunk in progress
once a second, so a recorder that dies loses at most the last second.

Replay (:func:`replay`): records are published in file order at their original receive
times relative to the first one, divided by ``speed`` (a recording is in receive order; a
wall-clock step backwards never reorders it). ``only`` selects streams (``body_parts``,
``robot_state``, ... or full keys); ``cell`` replays into another cell (keys are remapped);
``restamp`` rewrites every time stamp inside the messages through the replay clock
(``t -> start + (t - first_recv) / speed``), so consumers that judge staleness from the
source stamp (the safety service does) see the data as fresh, with the original ages
(scaled by ``speed``); without it the payloads are published byte for byte.

Replaying into a live cell: publishing a stream that a running service also publishes (e.g.
``robot/state`` while a robot bridge is alive) would give its subscribers two sources --
for ``qdot_safe`` or ``robot_state`` next to a real arm that is dangerous. :func:`replay`
therefore checks the liveliness tokens of the target cell first and refuses (``ReplayConflict``)
unless ``force``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from shared.summary import sample_summary
from shared.bus import Bus, Received
from shared.recording import RecordingWriter, open_recording
from shared.wire import JointVelocityCommand, Keys, RobotState, WireError, decode, encode

from services.monitor.dispatch import stream_name

__all__ = [
    "PUBLISHER_OF",
    "RecordStats",
    "ReplayConflict",
    "ReplayStats",
    "record",
    "replay",
    "resolve_streams",
]

log = logging.getLogger(__name__)

#: Stream -> the service that publishes it (its liveliness token is checked before a replay).
PUBLISHER_OF: dict[str, str] = {
    "body_parts": "perception",
    "perception_status": "perception",
    "qdot_perf": "controller",
    "qdot_safe": "safety",
    "safety_status": "safety",
    "robot_state": "robot_bridge",
}

# --------------------------------------------------------------------------------- record


@dataclass
class RecordStats:
    path: str
    cell: str
    duration_s: float = 0.0
    records: int = 0
    bytes: int = 0
    per_stream: dict[str, int] = field(default_factory=dict)
    write_errors: int = 0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def record(
    bus: Bus,
    cell: str,
    out: str | os.PathLike[str],
    *,
    duration_s: float | None = None,
    stop_event: threading.Event | None = None,
    overwrite: bool = False,
    on_progress: Callable[[RecordStats], Any] | None = None,
    progress_interval_s: float = 2.0,
) -> RecordStats:
    """Write every sample of ``cell`` to ``out`` until ``duration_s`` or ``stop_event``."""
    keys = Keys(cell)
    stop = stop_event or threading.Event()
    stats = RecordStats(path=str(out), cell=cell)
    counts: Counter[str] = Counter()
    lock = threading.Lock()
    writer = RecordingWriter(out, cell, overwrite=overwrite)
    open_flag = [True]

    def on_sample(sample: Received) -> None:
        now = time.time_ns()
        with lock:
            if not open_flag[0]:
                return
            try:
                writer.write(sample.key, sample.payload, now)
            except (OSError, ValueError):
                stats.write_errors += 1
                if stats.write_errors <= 3:
                    log.exception("record: cannot write %s", sample.key)
                return
            counts[stream_name(keys, sample.key)] += 1

    t0 = time.monotonic()
    sub = bus.subscribe(keys.all, on_sample)
    try:
        next_progress = t0 + progress_interval_s
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            if on_progress is not None and now >= next_progress:
                next_progress = now + progress_interval_s
                with lock:
                    stats.records, stats.per_stream = writer.records, dict(counts)
                    stats.bytes, stats.duration_s = writer.bytes_written, now - t0
                on_progress(stats)
            with lock:
                if open_flag[0]:
                    try:
                        writer.maybe_flush()  # an idle cell's last samples reach the disk too
                    except OSError:
                        stats.write_errors += 1
                        log.exception("record: cannot flush %s", out)
            wait = 0.05 if duration_s is None else min(0.05, max(0.0, duration_s - (now - t0)))
            stop.wait(wait)
    finally:
        sub.close()
        with lock:
            open_flag[0] = False
            writer.close()
            stats.records, stats.per_stream = writer.records, dict(counts)
            stats.bytes = writer.bytes_written
            stats.duration_s = time.monotonic() - t0
    return stats


# --------------------------------------------------------------------------------- replay


class ReplayConflict(RuntimeError):
    """A replayed stream is also published by a live service of the target cell."""


@dataclass
class ReplayStats:
    path: str
    source_cell: str
    target_cell: str
    speed: float
    published: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    restamp_failed: int = 0
    recording_span_s: float = 0.0
    duration_s: float = 0.0
    lateness_ms: dict[str, float] = field(default_factory=dict)
    stopped: bool = False

    @property
    def total(self) -> int:
        return int(sum(self.published.values()))

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["total"] = self.total
        return out


def resolve_streams(only: Iterable[str] | None, keys: Keys) -> set[str] | None:
    """``--only`` entries (comma lists allowed) -> stream names; None = everything.

    An entry is a stream name (``body_parts``), a key below the cell (``perception/body_parts``)
    or a full key (``hcbf/<cell>/perception/body_parts``).
    """
    if only is None:
        return None
    tokens = [t.strip() for item in only for t in str(item).split(",") if t.strip()]
    if not tokens:
        return None
    by_key = {key: stream_name(keys, key) for key in keys.message_types}
    names = set(by_key.values())
    out: set[str] = set()
    for token in tokens:
        if token in names:
            out.add(token)
            continue
        key = token if token.startswith(keys.root + "/") else f"{keys.root}/{token.strip('/')}"
        if key in by_key:
            out.add(by_key[key])
            continue
        if token.startswith("other:") or "/" in token.strip("/"):
            # a key this code does not know (e.g. recorded from a newer build): keep it
            out.add(stream_name(keys, key))
            continue
        raise ValueError(f"--only {token!r}: not a stream of cell {keys.cell!r} (choose from {', '.join(sorted(names))})")
    return out


def _remap(key: str, src: Keys, dst: Keys) -> str:
    prefix = src.root + "/"
    return dst.root + "/" + key[len(prefix):] if key.startswith(prefix) else key


def _restamp(payload: bytes, cls: type, shift: Callable[[int], int]) -> bytes:
    msg = decode(payload, cls)
    header = dataclasses.replace(msg.header, stamp_ns=shift(msg.header.stamp_ns))
    changes: dict[str, Any] = {"header": header}
    if isinstance(msg, JointVelocityCommand):
        changes["body_parts_stamp_ns"] = shift(msg.body_parts_stamp_ns)
        changes["state_stamp_ns"] = shift(msg.state_stamp_ns)
    elif isinstance(msg, RobotState):
        changes["last_command_stamp_ns"] = shift(msg.last_command_stamp_ns)
        changes["last_body_parts_stamp_ns"] = shift(msg.last_body_parts_stamp_ns)
    return encode(dataclasses.replace(msg, **changes))


def check_conflicts(bus: Bus, keys: Keys, streams: Iterable[str], timeout: float = 1.0) -> list[str]:
    """Streams whose publishing service is alive in ``keys``' cell (``stream (service)``)."""
    alive = bus.alive_now(keys.liveliness_all, timeout=timeout)
    out = []
    for s in sorted(set(streams)):
        service = PUBLISHER_OF.get(s)
        if service is not None and keys.liveliness(service) in alive:
            out.append(f"{s} ({service})")
    return out


def replay(
    bus: Bus,
    path: str | os.PathLike[str],
    *,
    speed: float = 1.0,
    only: Iterable[str] | None = None,
    cell: str | None = None,
    restamp: bool = False,
    force: bool = False,
    stop_event: threading.Event | None = None,
    start_delay_s: float = 0.0,
    on_progress: Callable[[ReplayStats], Any] | None = None,
) -> ReplayStats:
    """Publish the records of ``path`` on ``bus`` with their original timing (see module doc)."""
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed must be a finite number > 0, got {speed!r}")
    stop = stop_event or threading.Event()
    rec = open_recording(path)
    try:
        src = Keys(rec.header.cell)
        dst = Keys(cell) if cell else src
        selected = resolve_streams(only, src)
        if not force:
            check = selected if selected is not None else set(PUBLISHER_OF)
            conflicts = check_conflicts(bus, dst, check)
            if conflicts:
                raise ReplayConflict(
                    f"cell {dst.cell!r} already has a live publisher of {', '.join(conflicts)}: a replay would "
                    f"give its subscribers two sources. Stop that service, replay into another cell (--cell), "
                    f"leave the stream out (--only), or --force"
                )
        stats = ReplayStats(path=str(path), source_cell=src.cell, target_cell=dst.cell, speed=float(speed))
        types = src.message_types
        publishers: dict[str, Any] = {}
        published: Counter[str] = Counter()
        skipped: Counter[str] = Counter()
        lateness: list[int] = []
        first_recv: int | None = None
        last_recv = 0
        t0_mono = 0
        t0_wall = 0

        def shift(t: int) -> int:
            if t == 0:
                return 0
            return max(0, t0_wall + int(round((t - first_recv) / speed)))

        # Declare the publishers of the known keys first: the clock starts with them in place.
        for key in types:
            if selected is None or stream_name(src, key) in selected:
                publishers[_remap(key, src, dst)] = bus.publisher(_remap(key, src, dst), drop=False)
        if start_delay_s > 0:
            stop.wait(start_delay_s)
        for r in rec:
            if stop.is_set():
                stats.stopped = True
                break
            name = stream_name(src, r.key)
            if selected is not None and name not in selected:
                skipped[name] += 1
                continue
            if first_recv is None:
                first_recv = last_recv = r.recv_ns
                t0_mono = time.monotonic_ns()
                t0_wall = time.time_ns()
            recv = max(r.recv_ns, last_recv)  # receive order is kept even across a clock step
            last_recv = recv
            due = t0_mono + int((recv - first_recv) / speed)
            delay = due - time.monotonic_ns()
            if delay > 0 and stop.wait(delay / 1e9):
                stats.stopped = True
                break
            payload = r.payload
            if restamp and r.key in types:
                try:
                    payload = _restamp(payload, types[r.key], shift)
                except WireError:
                    stats.restamp_failed += 1  # published as recorded: subscribers reject it too
            key = _remap(r.key, src, dst)
            pub = publishers.get(key)
            if pub is None:
                pub = publishers[key] = bus.publisher(key, drop=False)
            pub.put(payload)
            lateness.append(time.monotonic_ns() - due)
            published[name] += 1
            if on_progress is not None and sum(published.values()) % 1000 == 0:
                stats.published = dict(published)
                on_progress(stats)
        stats.published = dict(published)
        stats.skipped = dict(skipped)
        stats.lateness_ms = sample_summary(lateness, scale=1e-6)
        if first_recv is not None:
            stats.recording_span_s = (last_recv - first_recv) / 1e9
            stats.duration_s = (time.monotonic_ns() - t0_mono) / 1e9
        return stats
    finally:
        rec.close()
