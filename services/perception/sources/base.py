"""The body-part source interface: what every perception back end (sim, replay, camera) provides.

A source turns whatever it watches into a :class:`shared.wire.BodyParts` message: the person
(people) as spheres in the robot base frame, with a velocity, a priority and a confidence per
part. The service (``services.perception.service``) polls it once per cycle, fills in the
header's sequence number and puts the message on the bus; it never looks inside the source.

Contract of :meth:`BodyPartSource.read` (called from the service loop, one thread):

* return a **new** message, or ``None`` when there is nothing new this cycle. ``None`` is also
  what a dead or unplugged camera returns: the service then stops publishing and reports
  itself stale, and the safety filter applies its staleness policy. A source never
  republishes an old frame to look alive.
* ``header.stamp_ns`` is the **capture** time on the ``time.time_ns()`` clock (not the time
  of the read): the safety filter judges staleness and latency from it.
* Positions and velocities are finite and in ``header.frame``: every source states its frame
  (``make_source`` gives it the service's configured ``frame``, normally ``"base"``; a replayed
  recording keeps the frame it was recorded with). ``header.seq`` is left to the service.
  The message is validated once, by the wire codec when the service publishes it; one that
  fails is dropped and counted, so a source may be imperfect but must not rely on that.
* ``read`` should be quick (well under one period at 60 Hz); a slow camera pipeline runs in
  its own thread and ``read`` hands over the newest result.
* ``read`` may raise: the service counts the error, logs it (rate-limited) and carries on.

Later sources (ZED 2i body tracking, RGB-D camera + pose model) implement the same class.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import ClassVar

import numpy as np

from shared.wire import DEFAULT_FRAME, BodyParts, Header, RobotState

__all__ = ["BodyPartSource", "Clock", "FrameError", "SourceError", "spheres"]

#: A wall clock in nanoseconds (``time.time_ns``); sources take one so tests can fake it.
Clock = Callable[[], int]


class SourceError(ValueError):
    """A source cannot be built or started (bad option, missing file...); says which option."""


class FrameError(ValueError):
    """A frame that cannot be used (wrong size, empty, mismatched depth...): skipped, counted."""


def spheres(
    stamp_ns: int,
    names: Sequence[str],
    positions: np.ndarray,
    velocities: np.ndarray,
    radii: Sequence[float],
    priorities: Sequence[int],
    *,
    frame: str,
    track_id: int = 0,
    confidence: float = 1.0,
) -> BodyParts:
    """Freshly measured spheres of one person (ages 0, one confidence); ``seq`` left at 0."""
    k = len(names)
    return BodyParts(
        header=Header(stamp_ns=int(stamp_ns), seq=0, frame=frame),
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

    def __init__(self, clock: Clock = time.time_ns, *, frame: str = DEFAULT_FRAME) -> None:
        self.clock = clock
        #: The frame the source's positions are in (``header.frame`` of what it returns).
        self.frame = frame

    def start(self) -> None:  # noqa: B027 - optional hook
        """Open the device, start capturing. Raise :class:`SourceError` if it cannot start.

        Called once the bus is open. Check options (files, scenario, device id) in the
        constructor instead, so that a bad option fails before the bus is opened.
        """

    @abstractmethod
    def read(self, now_ns: int, robot_state: RobotState | None) -> BodyParts | None:
        """The newest body parts if there are new ones since the last call, else ``None``.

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
