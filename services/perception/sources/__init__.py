"""Body-part sources: ``make_source(config)`` picks one by ``config.source``.

========  ==================================================================  ===========
source    what                                                                module
========  ==================================================================  ===========
``sim``   simulated person from a scenario (spring-damper chasing the EE)    ``sim``
``replay`` body parts from a bus recording or a JSON Lines file, re-timed    ``replay``
``zed``   ZED 2i body tracking (pyzed.sl, BODY_34), Kalman-tracked            ``zed``
``rgbd``  RGB-D camera + CPU pose model (MediaPipe, extra ``pose``), tracked  ``rgbd``
========  ==================================================================  ===========
"""

from __future__ import annotations

import time
from typing import Any

from .base import BodyPartSource, Clock, FrameError, SourceError, spheres

__all__ = ["PLANNED", "SOURCES", "BodyPartSource", "Clock", "FrameError", "SourceError", "make_source", "spheres"]

#: Sources that exist.
SOURCES: tuple[str, ...] = ("sim", "replay", "zed", "rgbd")
#: Sources named in the design but not implemented yet (none left).
PLANNED: tuple[str, ...] = ()


def make_source(config: Any, *, clock: Clock = time.time_ns) -> BodyPartSource:
    """The source ``config.source`` names, built from a ``PerceptionConfig`` (not started).

    Every source is told ``config.frame``, the frame it states in what it returns.
    """
    kind = getattr(config, "source", None)
    if kind == "sim":
        from .sim import SimPersonSource

        return SimPersonSource(config.scenario, config.seed, clock=clock, frame=config.frame)
    if kind == "replay":
        from .replay import ReplaySource

        if not config.replay_path:
            raise SourceError("source 'replay' needs replay_path (a recording or .jsonl file)")
        return ReplaySource(config.replay_path, config.replay_speed, config.replay_loop, clock=clock, frame=config.frame)
    if kind == "zed":
        from .zed import ZedSource

        return ZedSource.from_config(config, clock=clock)
    if kind == "rgbd":
        from .rgbd import RgbdSource

        return RgbdSource.from_config(config, clock=clock)
    if kind in PLANNED:
        raise SourceError(f"source {kind!r} is not implemented yet; choose one of {', '.join(SOURCES)}")
    raise SourceError(f"unknown source {kind!r}; choose one of {', '.join(SOURCES)}")
