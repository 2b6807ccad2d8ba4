"""Configuration of the perception service (``hcbf perception --print-config`` shows it)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from shared.config import BusConfig, ConfigError
from shared.scenario import BUILTIN

from .sources import PLANNED, SOURCES

__all__ = ["PerceptionConfig"]


@dataclass
class PerceptionConfig:
    """Settings of ``services.perception``; see docs/config.md for how they are loaded."""

    bus: BusConfig = field(default_factory=BusConfig)
    #: Cycle rate: how often the source is polled and BodyParts published (the paper's ZED 2i
    #: runs at 60 FPS). A replay plays frames no faster than this.
    rate_hz: float = 60.0
    #: Where body parts come from: "sim" or "replay" (later "zed", "rgbd").
    source: str = "sim"
    #: sim: a built-in scenario (easy, medium, hard) or a scenario file.
    scenario: str = "hard"
    #: sim: seed of the built-in scenario's start positions.
    seed: int = 0
    #: replay: a bus recording (shared.recording) or a .jsonl body-parts file.
    replay_path: str = ""
    #: replay: playback speed factor (2.0 = twice as fast).
    replay_speed: float = 1.0
    #: replay: start over at the end instead of going stale.
    replay_loop: bool = False
    #: How often PerceptionStatus is published.
    status_hz: float = 1.0
    #: Frame the published positions are expressed in (sources deliver the robot base frame).
    frame: str = "base"

    def validate(self) -> None:
        if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= 1000):
            raise ConfigError("rate_hz", f"must be in (0, 1000] Hz, got {self.rate_hz}")
        if not (math.isfinite(self.status_hz) and 0 < self.status_hz <= self.rate_hz):
            raise ConfigError("status_hz", f"must be in (0, rate_hz={self.rate_hz}] Hz, got {self.status_hz}")
        if self.source in PLANNED:
            raise ConfigError("source", f"{self.source!r} is not implemented yet; choose one of {', '.join(SOURCES)}")
        if self.source not in SOURCES:
            raise ConfigError("source", f"must be one of {', '.join(SOURCES)}, got {self.source!r}")
        if self.source == "sim":
            if self.scenario not in BUILTIN and not Path(self.scenario).is_file():
                raise ConfigError(
                    "scenario", f"must be a built-in ({', '.join(BUILTIN)}) or a scenario file, got {self.scenario!r}"
                )
            if self.seed < 0:
                raise ConfigError("seed", f"must be >= 0, got {self.seed}")
        if self.source == "replay":
            if not self.replay_path:
                raise ConfigError("replay_path", "source 'replay' needs a recording or .jsonl file to play")
            if not Path(self.replay_path).is_file():
                raise ConfigError("replay_path", f"no such file: {self.replay_path!r}")
        if not (math.isfinite(self.replay_speed) and self.replay_speed > 0):
            raise ConfigError("replay_speed", f"must be a finite number > 0, got {self.replay_speed}")
        if not 1 <= len(self.frame) <= 64:
            raise ConfigError("frame", f"must be 1-64 characters, got {self.frame!r}")
