"""Bus messages -> :class:`~services.monitor.rerun_log.CellLogger` calls.

:class:`WireLogger` takes raw samples ``(key, payload, wall_ns)`` of one cell, decodes and
validates them with ``shared.wire`` (a bad payload is counted per stream, never used), and
hands the decoded message to the logger. The monitor service calls it from its worker thread;
:func:`recording_to_rrd` runs it over a bus recording (``hcbf record``, MCAP), so a session
recorded on the robot can be looked at in rerun afterwards with the same pictures.

End-to-end latency is measured as in ``hcbf.stack.StackMonitor``: a body-part message's source
stamp to the arrival (``wall_ns``) of the first ``qdot_safe`` computed from it.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

from shared.recording import open_recording
from shared.wire import (
    BodyParts,
    JointVelocityCommand,
    Keys,
    PerceptionStatus,
    RobotState,
    SafetyStatus,
    WireError,
    decode,
)

from .rerun_log import CellLogger, open_stream

__all__ = ["WireLogger", "recording_to_rrd", "stream_name"]


def stream_name(keys: Keys, key: str) -> str:
    """Short name of a key of the cell: ``hcbf/c/perception/body_parts`` -> ``body_parts``."""
    names = {
        keys.body_parts: "body_parts",
        keys.perception_status: "perception_status",
        keys.qdot_perf: "qdot_perf",
        keys.qdot_safe: "qdot_safe",
        keys.safety_status: "safety_status",
        keys.robot_state: "robot_state",
    }
    name = names.get(key)
    if name is not None:
        return name
    prefix = keys.root + "/"
    return "other:" + (key[len(prefix):] if key.startswith(prefix) else key)


class WireLogger:
    """Decodes the samples of one cell and logs them (not thread-safe: one worker thread)."""

    def __init__(self, logger: CellLogger, keys: Keys) -> None:
        self.logger = logger
        self.keys = keys
        self.types = keys.message_types
        self.bad: Counter[str] = Counter()
        self.handled: Counter[str] = Counter()
        self._last_parts_stamp = 0
        self.latency_ms: list[float] = []

    def handle(self, key: str, payload: bytes, wall_ns: int) -> bool:
        """Log one sample; False if it was rejected (counted in ``bad``)."""
        name = stream_name(self.keys, key)
        cls = self.types.get(key)
        if cls is None:
            self.bad[name] += 1
            return False
        try:
            msg = decode(payload, cls)
        except WireError:
            self.bad[name] += 1
            return False
        self.handled[name] += 1
        lg = self.logger
        if isinstance(msg, RobotState):
            # The monitor shows a latched fault and why (and a state the bridge flags stale).
            mode = f"{msg.mode}: {msg.fault}" if msg.fault else msg.mode
            lg.robot_state(wall_ns, msg.q, ee=msg.ee_position, mode=f"{mode} (stale)" if msg.stale else mode)
        elif isinstance(msg, BodyParts):
            lg.body_parts(
                wall_ns,
                msg.names,
                msg.positions,
                msg.velocities,
                msg.radii,
                msg.priorities,
                keypoints=msg.keypoints,
                keypoint_names=msg.keypoint_names,
                track_ids=msg.track_ids,
            )
        elif isinstance(msg, JointVelocityCommand):
            if key == self.keys.qdot_safe:
                lg.command(wall_ns, "safety", msg.qdot)
                stamp = msg.body_parts_stamp_ns
                if stamp and stamp != self._last_parts_stamp:
                    self._last_parts_stamp = stamp
                    ms = (wall_ns - stamp) / 1e6
                    self.latency_ms.append(ms)
                    lg.latency(wall_ns, ms)
            else:
                lg.command(wall_ns, "controller", msg.qdot, p_des=msg.p_des)
        elif isinstance(msg, SafetyStatus):
            lg.safety_status(
                wall_ns,
                msg.status,
                deltas=msg.deltas,
                min_h=msg.min_h,
                solve_us=msg.solve_us,
                iterations=msg.iterations,
                stale=msg.stale,
                bad_messages=msg.bad_messages,
                stop_reason=msg.stop_reason,
                mode=msg.mode,
                margins=msg.margins,
            )
        elif isinstance(msg, PerceptionStatus):
            lg.perception_status(
                wall_ns,
                source=msg.source,
                fps=msg.fps,
                stale=msg.stale,
                people=msg.people,
                bad_frames=msg.bad_frames,
                detail=msg.detail,
            )
        return True


def recording_to_rrd(
    recording: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    scene_hz: float = 20.0,
    rates_interval_s: float = 1.0,
) -> dict[str, int]:
    """Write the rerun recording of a bus recording (the monitor's pictures, after the fact).

    Returns the number of records handled per stream (and ``"bad"``).
    """
    rec_file = open_recording(recording)
    keys = Keys(rec_file.header.cell)
    stream = open_stream(save=Path(out), recording_id=f"hcbf-{Path(recording).stem}")
    logger = CellLogger(stream, time_kind="timestamp", scene_hz=scene_hz)
    wire = WireLogger(logger, keys)
    counts: Counter[str] = Counter()
    window_start: int | None = None
    window: Counter[str] = Counter()
    last_ns = 0
    try:
        with rec_file:
            for r in rec_file:
                name = stream_name(keys, r.key)
                counts[name] += 1
                window[name] += 1
                if window_start is None:
                    window_start = r.recv_ns
                elif r.recv_ns - window_start >= rates_interval_s * 1e9:
                    dt = (r.recv_ns - window_start) / 1e9
                    logger.rates(r.recv_ns, {k: v / dt for k, v in window.items()})
                    logger.bad_messages(r.recv_ns, dict(wire.bad))
                    window.clear()
                    window_start = r.recv_ns
                wire.handle(r.key, r.payload, r.recv_ns)
                if logger.pending() > 20000:
                    logger.flush()
                last_ns = r.recv_ns
        if window_start is not None and last_ns > window_start:
            dt = (last_ns - window_start) / 1e9
            logger.rates(last_ns, {k: v / dt for k, v in window.items()})
        if wire.bad and window_start is not None:
            logger.bad_messages(last_ns, dict(wire.bad))
    finally:
        logger.close()
    out_counts = dict(counts)
    out_counts["bad"] = sum(wire.bad.values())
    return out_counts
