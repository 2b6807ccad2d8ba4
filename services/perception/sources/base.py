"""The body-part source interface: what every perception back end (sim, replay, camera) provides.

A source turns whatever it watches into a :class:`BodyPartsFrame`: the person (people) as
spheres in the robot base frame, with a velocity, a priority and a confidence per part. The
service (``services.perception.service``) polls it once per cycle and puts what it returns
on the bus; it never looks inside the source.

Contract of :meth:`BodyPartSource.read` (called from the service loop, one thread):

* return a **new** frame, or ``None`` when there is nothing new this cycle. ``None`` is also
  what a dead or unplugged camera returns: the service then stops publishing and reports
  itself stale, and the safety filter applies its staleness policy. A source never
  republishes an old frame to look alive.
* ``stamp_ns`` is the **capture** time on the ``time.time_ns()`` clock (not the time of the
  read): the safety filter judges staleness and latency from it.
* Positions and velocities are finite and in the robot base frame (``frame`` = ``None``
  means the service's configured frame, normally ``"base"``). The service validates every
  frame with the wire codec before publishing; a frame that fails is dropped and counted,
  so a source may be imperfect but must not rely on that.
* ``read`` should be quick (well under one period at 60 Hz); a slow camera pipeline runs in
  its own thread and ``read`` hands over the newest result.
* ``read`` may raise: the service counts the error, logs it (rate-limited) and carries on.

Later sources (ZED 2i body tracking, RGB-D camera + pose model) implement the same class.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from shared.wire import BodyParts, Header, RobotState

__all__ = ["BodyPartSource", "BodyPartsFrame", "Clock", "FrameError", "SourceError"]

#: A wall clock in nanoseconds (``time.time_ns``); sources take one so tests can fake it.
Clock = Callable[[], int]


class SourceError(ValueError):
    """A source cannot be built or started (bad option, missing file...); says which option."""


class FrameError(ValueError):
    """A frame that cannot be used (wrong size, empty, mismatched depth...): skipped, counted."""


@dataclass
class BodyPartsFrame:
    """One observation of the person (people): ``k`` spheres, all arrays of length ``k``.

    The same fields as :class:`shared.wire.BodyParts` without the header: the service adds
    the header (sequence number, frame) when it publishes.
    """

    #: Capture time, ``time.time_ns()`` clock.
    stamp_ns: int
    names: list[str]
    track_ids: np.ndarray  # (k,) int, person track id, -1 if the source does not track
    positions: np.ndarray  # (k, 3) m, sphere centres, robot base frame
    velocities: np.ndarray  # (k, 3) m/s
    radii: np.ndarray  # (k,) m
    priorities: np.ndarray  # (k,) int, 0 = highest (head)
    ages_s: np.ndarray  # (k,) s since each part was last measured
    confidences: np.ndarray  # (k,) in [0, 1]
    keypoints: np.ndarray | None = None  # (K, 3) raw skeleton points (visualisation only)
    keypoint_names: list[str] | None = None  # (K,)
    #: Frame the data is in; ``None``: the service's configured frame.
    frame: str | None = None

    @property
    def k(self) -> int:
        return len(self.names)

    @property
    def people(self) -> int:
        """Distinct track ids (untracked parts, id -1, count as one person together)."""
        return int(len(np.unique(np.asarray(self.track_ids)))) if self.k else 0

    def to_message(self, seq: int, frame: str = "base") -> BodyParts:
        """The wire message (not validated here: ``shared.wire.encode`` does that)."""
        keypoints = np.zeros((0, 3)) if self.keypoints is None else self.keypoints
        return BodyParts(
            header=Header(stamp_ns=self.stamp_ns, seq=seq, frame=self.frame or frame),
            names=list(self.names),
            track_ids=self.track_ids,
            positions=self.positions,
            velocities=self.velocities,
            radii=self.radii,
            priorities=self.priorities,
            ages_s=self.ages_s,
            confidences=self.confidences,
            keypoints=keypoints,
            keypoint_names=list(self.keypoint_names or []),
        )

    @classmethod
    def from_message(cls, msg: BodyParts) -> BodyPartsFrame:
        """A frame holding the data of a (decoded, hence valid) message."""
        return cls(
            stamp_ns=msg.header.stamp_ns,
            names=list(msg.names),
            track_ids=msg.track_ids.copy(),
            positions=msg.positions.copy(),
            velocities=msg.velocities.copy(),
            radii=msg.radii.copy(),
            priorities=msg.priorities.copy(),
            ages_s=msg.ages_s.copy(),
            confidences=msg.confidences.copy(),
            keypoints=msg.keypoints.copy() if len(msg.keypoint_names) else None,
            keypoint_names=list(msg.keypoint_names) if len(msg.keypoint_names) else None,
            frame=msg.header.frame,
        )

    @classmethod
    def spheres(
        cls,
        stamp_ns: int,
        names: Sequence[str],
        positions: np.ndarray,
        velocities: np.ndarray,
        radii: Sequence[float],
        priorities: Sequence[int],
        *,
        track_id: int = 0,
        confidence: float = 1.0,
    ) -> BodyPartsFrame:
        """A frame of freshly measured spheres of one person (ages 0, one confidence)."""
        k = len(names)
        return cls(
            stamp_ns=int(stamp_ns),
            names=list(names),
            track_ids=np.full(k, track_id, dtype=np.int64),
            positions=np.asarray(positions, dtype=np.float64).reshape(k, 3),
            velocities=np.asarray(velocities, dtype=np.float64).reshape(k, 3),
            radii=np.asarray(radii, dtype=np.float64),
            priorities=np.asarray(priorities, dtype=np.int64),
            ages_s=np.zeros(k),
            confidences=np.full(k, float(confidence)),
        )


class BodyPartSource(ABC):
    """Where body parts come from. Lifecycle: ``start()``, ``read()`` each cycle, ``close()``."""

    #: Short identifier, published as ``PerceptionStatus.source`` ("sim", "replay", "zed"...).
    name: ClassVar[str] = "source"

    def __init__(self, clock: Clock = time.time_ns) -> None:
        self.clock = clock

    def start(self) -> None:  # noqa: B027 - optional hook
        """Open the device, start capturing. Raise :class:`SourceError` if it cannot start.

        Called once the bus is open. Check options (files, scenario, device id) in the
        constructor instead, so that a bad option fails before the bus is opened.
        """

    @abstractmethod
    def read(self, now_ns: int, robot_state: RobotState | None) -> BodyPartsFrame | None:
        """The newest frame if there is one since the last call, else ``None``.

        ``now_ns`` is the service's ``time.monotonic_ns()`` for this cycle (sources that pace
        themselves use it, never the wall clock, so tests can drive them); ``robot_state``
        the newest valid :class:`~shared.wire.RobotState` or ``None`` if none arrived yet.
        """

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device; idempotent."""

    @property
    def fps(self) -> float:
        """The source's own frame rate (camera or recording), 0.0 if unknown."""
        return 0.0

    @property
    def detail(self) -> str:
        """One line for humans: what the source is doing (goes into PerceptionStatus.detail)."""
        return ""
