"""Configuration of the monitor service (``python -m services.monitor --print-config``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from shared.config import BusConfig, ConfigError
from shared.config_fields import bounded


@dataclass
class MonitorConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    #: Housekeeping cycles per second (warnings about drops); the logging runs in a worker.
    rate_hz: float = bounded(1.0, ge=0.1, le=100.0, unit="Hz")
    #: Sinks (at least one): an .rrd file ("{time}" is replaced by the UTC start time, e.g.
    #: ``/data/out/monitor-{time}.rrd``), a viewer spawned on this machine, a viewer URL such
    #: as ``rerun+http://10.0.0.7:9876/proxy``.
    save: str = ""
    spawn: bool = False
    spawn_port: int = bounded(9876, ge=1, le=65535, note="(a TCP port)")
    viewer: str = ""
    #: Samples waiting for the worker; when full the OLDEST is dropped (and counted): the
    #: monitor falls behind by dropping, never by queueing or by slowing the bus.
    queue_size: int = bounded(4096, ge=16, le=1_000_000)
    #: Robot states handed to the worker per second (the 250 Hz - 1 kHz stream is counted, and
    #: decimated in the subscriber callback before it reaches the queue).
    state_hz: float = bounded(50.0, ge=0.1, le=10000.0, unit="Hz")
    #: 3D scene updates per second (robot and person each).
    scene_hz: float = bounded(20.0, ge=0.1, le=10000.0, unit="Hz")
    #: How often buffered time series are sent to the sinks, and rates/backlog are logged.
    flush_interval_s: float = bounded(0.5, ge=0.01, le=60.0, unit="s")
    stats_interval_s: float = bounded(1.0, ge=0.01, le=60.0, unit="s")
    #: Barrier margin of Eq. 11 (as the safety filter's ``epsilon``) for the sphere colours,
    #: and the h at which a sphere is fully green.
    epsilon: float = bounded(0.02, ge=0.0, unit="m")
    #: Barrier geometry to draw (the safety service's: preset or collision-model file).
    geometry: str = "fr3_hand"
    h_safe: float = bounded(0.25, gt=0.0, unit="m")
    #: Lower the monitor's CPU priority, applied before the bus and rerun start their threads
    #: (which inherit it): ``sched_idle`` (Linux SCHED_IDLE: runs only on CPU time nobody else
    #: wants) and a nice increment. On a shared machine the control path comes first; a starved
    #: monitor drops samples (counted) instead of delaying anyone.
    sched_idle: bool = True
    nice: int = bounded(10, ge=0, le=19)
    #: Write the monitor's counters (received, dropped, logged per stream) here at exit.
    stats_json: str = ""

    def validate(self) -> None:
        if self.viewer and not self.viewer.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise ConfigError(
                "viewer", f"must be a rerun URL such as rerun+http://HOST:9876/proxy, got {self.viewer!r}"
            )

    def has_sink(self) -> bool:
        return bool(self.save or self.spawn or self.viewer)
