"""Configuration of the monitor service (``python -m services.monitor --print-config``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from shared.config import BusConfig, ConfigError


@dataclass
class MonitorConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    #: Housekeeping cycles per second (warnings about drops); the logging runs in a worker.
    rate_hz: float = 1.0
    #: Sinks (at least one): an .rrd file ("{time}" is replaced by the UTC start time, e.g.
    #: ``/data/out/monitor-{time}.rrd``), a viewer spawned on this machine, a viewer URL such
    #: as ``rerun+http://10.0.0.7:9876/proxy``.
    save: str = ""
    spawn: bool = False
    spawn_port: int = 9876
    viewer: str = ""
    #: Samples waiting for the worker; when full the OLDEST is dropped (and counted): the
    #: monitor falls behind by dropping, never by queueing or by slowing the bus.
    queue_size: int = 4096
    #: Robot states handed to the worker per second (the 250 Hz - 1 kHz stream is counted, and
    #: decimated in the subscriber callback before it reaches the queue).
    state_hz: float = 50.0
    #: 3D scene updates per second (robot and person each).
    scene_hz: float = 20.0
    #: How often buffered time series are sent to the sinks, and rates/backlog are logged.
    flush_interval_s: float = 0.5
    stats_interval_s: float = 1.0
    #: Barrier margin of Eq. 11 (as the safety filter's ``epsilon``) for the sphere colours,
    #: and the h at which a sphere is fully green.
    epsilon: float = 0.02
    #: Barrier geometry to draw (the safety service's: preset or collision-model file).
    geometry: str = "fr3_hand"
    h_safe: float = 0.25
    #: Lower the monitor's CPU priority, applied before the bus and rerun start their threads
    #: (which inherit it): ``sched_idle`` (Linux SCHED_IDLE: runs only on CPU time nobody else
    #: wants) and a nice increment. On a shared machine the control path comes first; a starved
    #: monitor drops samples (counted) instead of delaying anyone.
    sched_idle: bool = True
    nice: int = 10
    #: Write the monitor's counters (received, dropped, logged per stream) here at exit.
    stats_json: str = ""

    def validate(self) -> None:
        if not (math.isfinite(self.rate_hz) and 0.1 <= self.rate_hz <= 100.0):
            raise ConfigError("rate_hz", f"must be in [0.1, 100] Hz, got {self.rate_hz}")
        if not 16 <= self.queue_size <= 1_000_000:
            raise ConfigError("queue_size", f"must be in [16, 1000000], got {self.queue_size}")
        for name in ("state_hz", "scene_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.1 <= value <= 10000.0):
                raise ConfigError(name, f"must be in [0.1, 10000] Hz, got {value}")
        for name in ("flush_interval_s", "stats_interval_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.01 <= value <= 60.0):
                raise ConfigError(name, f"must be in [0.01, 60] s, got {value}")
        if not (math.isfinite(self.epsilon) and self.epsilon >= 0):
            raise ConfigError("epsilon", f"must be >= 0, got {self.epsilon}")
        if not (math.isfinite(self.h_safe) and self.h_safe > 0):
            raise ConfigError("h_safe", f"must be > 0, got {self.h_safe}")
        if not 0 <= self.nice <= 19:
            raise ConfigError("nice", f"must be in [0, 19], got {self.nice}")
        if not 1 <= self.spawn_port <= 65535:
            raise ConfigError("spawn_port", f"must be a TCP port, got {self.spawn_port}")
        if self.viewer and not self.viewer.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise ConfigError(
                "viewer", f"must be a rerun URL such as rerun+http://HOST:9876/proxy, got {self.viewer!r}"
            )

    def has_sink(self) -> bool:
        return bool(self.save or self.spawn or self.viewer)
