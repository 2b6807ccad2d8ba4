"""Perception service: publishes the person as body-part spheres at the camera rate.

Wiring (one cycle per ``rate_hz``, 60 Hz like the paper's ZED 2i)::

    inputs   robot/state          RobotState   newest valid one (the sim person chases its EE)
    policy   parts = source.read(now, robot_state)        sim | replay | zed | rgbd
             None        -> publish nothing (a dead camera makes the output stale)
             BodyParts   -> header.seq filled in, validated by shared.wire.encode
                            invalid (non-finite, mis-shaped...) -> dropped, counted, logged
             read raises -> counted, logged (rate-limited), the loop keeps going
    outputs  perception/body_parts  BodyParts         one per new frame, stamped by the
                                                      source at capture, in the
                                                      frame the source states
             perception/status      PerceptionStatus  at start, then every 1/status_hz:
                                                      source, fps achieved since the last
                                                      status, stale (no frame published
                                                      for > 3 frame periods), people,
                                                      bad frames

The source is built (told the configured ``frame``, scenario loaded, recording checked) before
the bus is opened, so a bad option fails at once with exit code 2 instead of after connecting.
"""

from __future__ import annotations

import logging
import sys
import threading
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from shared.bus import Bus
from shared.service import Service
from shared.wire import BodyParts, Header, Keys, PerceptionStatus, RobotState, encode, make_header

from .config import PerceptionConfig
from .sources import BodyPartSource, SourceError, make_source

__all__ = ["PerceptionService", "STALE_PERIODS"]

log = logging.getLogger("hcbf.perception")

#: The output is stale when no frame was published for more than this many periods.
STALE_PERIODS = 3.0
_MAX_DETAIL = 4096


class PerceptionService(Service):
    """Perception: publishes the person as body-part spheres (BodyParts) and PerceptionStatus."""

    name = "perception"
    config_class = PerceptionConfig

    def __init__(
        self,
        config: PerceptionConfig,
        stop_event: threading.Event | None = None,
        *,
        source: BodyPartSource | None = None,
    ) -> None:
        super().__init__(config, stop_event)
        self.source = source if source is not None else make_source(config)
        self.frames_published = 0
        self.last_frame_ns: int | None = None  # monotonic time of the last published frame
        self.last_people = 0
        self._parts_seq = 0
        self._status_due_ns: int | None = None
        self._status_frames = 0
        self._status_since_ns = 0
        self._state_inbox: Any = None
        self._parts_pub: Any = None
        self._status_pub: Any = None

    # -- wiring ------------------------------------------------------------------------
    def setup(self, bus: Bus, keys: Keys) -> None:
        self._state_inbox = self.inbox(bus, keys.robot_state, RobotState, "robot_state")
        self._parts_pub = bus.publisher(keys.body_parts)
        self._status_pub = bus.publisher(keys.perception_status)
        self.source.start()
        log.info("perception: source %s: %s", self.source.name, self.source.detail)

    def teardown(self) -> None:
        self.source.close()

    # -- one cycle ---------------------------------------------------------------------
    def tick(self, now_ns: int) -> None:
        inbound = self._state_inbox.poll()
        parts = self._read(now_ns, inbound.message if inbound is not None else None)
        if parts is not None:
            self._publish_parts(parts, now_ns)
        if self._status_due_ns is None or now_ns >= self._status_due_ns:
            self._publish_status(now_ns)

    def _read(self, now_ns: int, state: RobotState | None) -> BodyParts | None:
        try:
            return self.source.read(now_ns, state)
        except Exception as exc:  # a broken source must not take the service down
            self.bad.record("source", exc, "source read failed")
            return None

    def _publish_parts(self, parts: Any, now_ns: int) -> None:
        try:
            if not isinstance(parts, BodyParts):
                raise TypeError(f"source returned {type(parts).__name__}, not BodyParts")
            # A copy with this publisher's seq and the current schema (a replayed recording may
            # hold older ones); the source's message is left as it is, a replay keeps its own.
            # The seq is taken only once the message passed validation, so dropped frames
            # leave no gaps: a gap on the wire always means a lost message.
            h = parts.header
            msg = replace(parts, header=Header(stamp_ns=h.stamp_ns, seq=self._parts_seq, frame=h.frame))
            payload = encode(msg)  # validation: never a non-finite or mis-shaped message
        except Exception as exc:  # WireError mostly; anything else a source got wrong, too
            self.bad.record("frame", exc, "frame dropped, fails validation")
            return
        self._parts_seq += 1
        self._parts_pub.put(payload)
        self.frames_published += 1
        self._status_frames += 1
        self.last_frame_ns = now_ns
        self.last_people = msg.people

    # -- status ------------------------------------------------------------------------
    def stale(self, now_ns: int) -> bool:
        """No frame published for more than STALE_PERIODS frame periods (or none yet)."""
        if self.last_frame_ns is None:
            return True
        return (now_ns - self.last_frame_ns) / 1e9 > STALE_PERIODS * self.frame_period_s

    @property
    def frame_period_s(self) -> float:
        """Expected time between frames: the cycle period, or the source's own frame period if
        it is slower (a 20 Hz recording replayed by a 60 Hz service is not stale)."""
        fps = self.source.fps
        return max(self.period_s, 1.0 / fps) if fps > 0 else self.period_s

    def status(self, now_ns: int) -> PerceptionStatus:
        elapsed = (now_ns - self._status_since_ns) / 1e9 if self._status_due_ns is not None else 0.0
        fps = self._status_frames / elapsed if elapsed > 0 else 0.0
        stale = self.stale(now_ns)
        try:
            parts = [str(self.source.detail)]
        except Exception as exc:  # status must go out even if the source is broken
            parts = [f"source detail failed: {type(exc).__name__}"]
        if self.bad.count("source"):
            parts.append(f"{self.bad.count('source')} source errors")
        for name, count in sorted(self.bad.snapshot().items()):
            parts.append(f"{count} bad {name} messages")
        if stale:
            parts.append("stale: no frame yet" if self.last_frame_ns is None else "stale: no new frame")
        detail = "; ".join(p for p in parts if p)[:_MAX_DETAIL]
        return PerceptionStatus(
            header=make_header(self.next_seq("status"), self.config.frame),
            source=self.source.name,
            fps=fps,
            stale=stale,
            people=0 if stale else self.last_people,
            bad_frames=self.bad.count("frame"),
            detail=detail,
        )

    def _publish_status(self, now_ns: int) -> None:
        msg = self.status(now_ns)
        period_ns = int(1e9 / self.config.status_hz)
        self._status_due_ns = (self._status_due_ns or now_ns) + period_ns
        if self._status_due_ns <= now_ns:  # fell behind: don't burst
            self._status_due_ns = now_ns + period_ns
        self._status_frames = 0
        self._status_since_ns = now_ns
        self._status_pub.put(encode(msg))

    # -- entry point -------------------------------------------------------------------
    @classmethod
    def main(cls, argv: Sequence[str] | None = None) -> int:
        try:
            return super().main(argv)
        except SourceError as exc:
            print(f"hcbf {cls.name}: {exc}", file=sys.stderr)
            return 2
