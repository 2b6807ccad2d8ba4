"""A rerun recording stream with its sinks, and the viewer layout it opens with."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

__all__ = ["APPLICATION_ID", "default_blueprint", "open_stream"]

APPLICATION_ID = "hcbf"


def default_blueprint(n_joints: int = 7) -> rrb.Blueprint:
    """The viewer layout: the cell in 3D with the event log, and tabs of time series."""
    joints = [
        rrb.TimeSeriesView(origin=f"timeseries/qdot/joint{j}", name=f"joint {j}: qdot perf vs safe")
        for j in range(1, n_joints + 1)
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="cell"),
                rrb.TextLogView(origin="log", name="events"),
                row_shares=[4, 1],
            ),
            rrb.Tabs(
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="timeseries/distance", name="min distance per body part (m)"),
                    rrb.TimeSeriesView(origin="timeseries/delta", name="relaxation per level"),
                    rrb.TimeSeriesView(origin="timeseries/safety/status", name="safety status"),
                    rrb.TimeSeriesView(origin="timeseries/safety/solve_us", name="filter time (us)"),
                    name="safety",
                ),
                rrb.Grid(*joints, name="qdot perf vs safe"),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="timeseries/latency_ms", name="end-to-end latency (ms)"),
                    rrb.TimeSeriesView(origin="timeseries/rate_hz", name="message rates (Hz)"),
                    rrb.TimeSeriesView(origin="timeseries/bad_messages", name="bad messages"),
                    rrb.TimeSeriesView(origin="timeseries/monitor", name="monitor backlog"),
                    name="bus",
                ),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def open_stream(
    *,
    save: str | Path | None = None,
    spawn: bool = False,
    viewer: str | None = None,
    spawn_port: int = 9876,
    recording_id: str | None = None,
    application_id: str = APPLICATION_ID,
    blueprint: rrb.Blueprint | None = None,
) -> rr.RecordingStream:
    """A recording stream with its sinks: a file (``save``), a spawned viewer, a viewer URL.

    At least one sink is required (a stream without one buffers everything in memory).
    """
    if not (save or spawn or viewer):
        raise ValueError("no rerun sink: give a file to save to, spawn a viewer, or a viewer URL to connect to")
    rec = rr.RecordingStream(application_id, recording_id=recording_id or f"{application_id}-{time.time_ns()}")
    sinks: list[Any] = []
    if save:
        path = Path(save)
        if path.is_dir():
            raise ValueError(f"{path} is a directory: give a file name, e.g. {path / 'run.rrd'}")
        path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(path)))
    if spawn:
        rr.spawn(port=spawn_port, connect=False, recording=rec)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{spawn_port}/proxy"))
    if viewer:
        sinks.append(rr.GrpcSink(viewer))
    rec.set_sinks(*sinks, default_blueprint=blueprint if blueprint is not None else default_blueprint())
    return rec
