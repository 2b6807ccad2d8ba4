"""``hcbf report``: the risk summary of a bus recording.

One pass over the recording (``shared.recording``, MCAP, in receive order; a recording cut
short by a crash is read to its last complete chunk with a warning, which the report repeats), decoding every message like a subscriber would:

* **min distance per body part**: for each ``body_parts`` message, the smallest surface
  distance (centre distance minus both radii) between each part and the robot's collision
  spheres (``RobotModel``, the same spheres the filter uses) at the newest ``robot_state``
  received before it; the minimum over the run, when it happened, and the share of frames
  closer than ``close_m``. The filter's own smallest barrier value per part (``min_h`` of
  ``safety_status``) is reported beside it.
* **time relaxed per level**: each ``safety_status`` holds until the next one (gaps longer
  than ``max_gap_s`` count only ``max_gap_s``); time with ``deltas[level] > 0`` per level, the
  largest delta, and the time per status (ok, relaxed, degraded, infeasible, stop, hold).
* **stops and their causes**: episodes of status ``stop`` (safety's ``stop_reason``), and
  robot-bridge stops (``robot_state.mode`` leaving ``moving`` while safety was not stopping:
  the watchdog ramp when no fresh ``qdot_safe`` arrived), grouped by cause with count and time.
* **latency**: a body-part message's stamp to the recorder's arrival time of the first
  ``qdot_safe`` computed from it (percentiles). Same clock when the recorder, perception and
  safety share a machine; across machines it includes their clock offset.
"""

from __future__ import annotations

import math
import os
import warnings
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared.recording import RecordingTruncatedWarning, open_recording
from shared.wire import (
    STATUSES,
    BodyParts,
    JointVelocityCommand,
    Keys,
    RobotMode,
    RobotState,
    SafetyStatus,
    Status,
    WireError,
    decode,
)

from services.monitor.dispatch import stream_name
from shared.jsonio import json_safe

__all__ = ["Report", "format_report", "plot_report", "report"]

DELTA_EPS = 1e-6


@dataclass
class _Episode:
    cause: str
    start_ns: int
    end_ns: int | None = None


@dataclass
class Report:
    path: str
    cell: str
    duration_s: float = 0.0
    records: dict[str, int] = field(default_factory=dict)
    rates_hz: dict[str, float] = field(default_factory=dict)
    bad_records: dict[str, int] = field(default_factory=dict)
    truncated: str = ""
    body_parts: list[dict[str, Any]] = field(default_factory=list)
    levels: list[dict[str, Any]] = field(default_factory=list)
    status_time_s: dict[str, float] = field(default_factory=dict)
    stops: list[dict[str, Any]] = field(default_factory=list)
    stop_episodes: list[dict[str, Any]] = field(default_factory=list)
    latency_ms: dict[str, float] = field(default_factory=dict)
    #: time series for the plot: name -> (t_s array, value array)
    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k != "series"}
        return json_safe(out)



def _percentiles(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return {"samples": 0, "p50": float("nan"), "p90": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {
        "samples": int(arr.size),
        "p50": float(np.percentile(arr, 50)),
        "p90": float(np.percentile(arr, 90)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
        "mean": float(arr.mean()),
    }


def report(
    path: str | os.PathLike[str],
    *,
    model: Any = None,
    close_m: float = 0.1,
    max_gap_s: float = 1.0,
) -> Report:
    """Compute the risk summary of the recording at ``path`` (see the module doc)."""
    if model is None:
        from shared.robot.model import RobotModel

        model = RobotModel()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingTruncatedWarning)
        rec = open_recording(path)
        keys = Keys(rec.header.cell)
        out = Report(path=str(path), cell=keys.cell)
        types = keys.message_types
        counts: Counter[str] = Counter()
        bad: Counter[str] = Counter()
        first_ns: int | None = None
        last_ns = 0

        # distances
        state: RobotState | None = None
        kin = None
        kin_seq: tuple[int, int] | None = None
        d_min: dict[str, float] = {}
        d_min_t: dict[str, float] = {}
        priority: dict[str, int] = {}
        frames: Counter[str] = Counter()
        close: Counter[str] = Counter()
        dist_series: dict[str, list[tuple[int, float]]] = defaultdict(list)
        # safety status
        statuses: list[tuple[int, SafetyStatus]] = []
        # latency
        latency: list[float] = []
        lat_series: list[tuple[int, float]] = []
        last_parts_stamp = 0
        # robot-bridge stops
        robot_modes: list[tuple[int, str, float]] = []
        with rec:
            for r in rec:
                name = stream_name(keys, r.key)
                counts[name] += 1
                first_ns = r.recv_ns if first_ns is None else first_ns
                last_ns = max(last_ns, r.recv_ns)
                cls = types.get(r.key)
                if cls is None:
                    continue
                try:
                    msg = decode(r.payload, cls)
                except WireError:
                    bad[name] += 1
                    continue
                if isinstance(msg, RobotState):
                    state = msg
                    if not robot_modes or robot_modes[-1][1] != msg.mode:
                        robot_modes.append((r.recv_ns, msg.mode, msg.command_age_s))
                elif isinstance(msg, BodyParts):
                    if state is None or msg.k == 0 or len(state.q) != model.n:
                        continue
                    ident = (state.header.stamp_ns, state.header.seq)
                    if ident != kin_seq:
                        kin, kin_seq = model.compute(state.q), ident
                    if not len(kin.sphere_positions):
                        continue
                    d = np.linalg.norm(kin.sphere_positions[None] - msg.positions[:, None], axis=2)
                    surface = (d - kin.sphere_radii[None] - msg.radii[:, None]).min(axis=1)
                    for part, prio, value in zip(msg.names, msg.priorities.tolist(), surface.tolist()):
                        frames[part] += 1
                        priority[part] = int(prio)
                        if value < close_m:
                            close[part] += 1
                        if value < d_min.get(part, math.inf):
                            d_min[part] = value
                            d_min_t[part] = r.recv_ns
                        dist_series[part].append((r.recv_ns, value))
                elif isinstance(msg, JointVelocityCommand):
                    if r.key == keys.qdot_safe and msg.body_parts_stamp_ns and msg.body_parts_stamp_ns != last_parts_stamp:
                        last_parts_stamp = msg.body_parts_stamp_ns
                        ms = (r.recv_ns - msg.body_parts_stamp_ns) / 1e6
                        latency.append(ms)
                        lat_series.append((r.recv_ns, ms))
                elif isinstance(msg, SafetyStatus):
                    statuses.append((r.recv_ns, msg))
    for w in caught:
        if issubclass(w.category, RecordingTruncatedWarning):
            out.truncated = str(w.message)
        else:  # pragma: no cover - pass other warnings on
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)

    t0 = first_ns or 0
    out.duration_s = (last_ns - t0) / 1e9 if first_ns is not None else 0.0
    out.records = dict(counts)
    out.rates_hz = {k: v / out.duration_s for k, v in counts.items()} if out.duration_s > 0 else {}
    out.bad_records = dict(bad)

    # -- distances per body part
    for part in sorted(d_min, key=lambda p: (priority.get(p, 99), p)):
        min_h = [m.min_h[part] for _, m in statuses if part in m.min_h]
        out.body_parts.append(
            {
                "name": part,
                "priority": priority[part],
                "d_min_m": d_min[part],
                "d_min_at_s": (d_min_t[part] - t0) / 1e9,
                "frames": frames[part],
                f"share_closer_than_{close_m:g}m": close[part] / frames[part] if frames[part] else 0.0,
                "filter_min_h_m": min(min_h) if min_h else float("nan"),
            }
        )
        pts = dist_series[part]
        out.series[f"distance/{part}"] = (
            np.array([(t - t0) / 1e9 for t, _ in pts]),
            np.array([v for _, v in pts]),
        )

    # -- safety status: time per status, relaxed per level, stops
    intervals = []
    for i, (t, _) in enumerate(statuses):
        if i + 1 < len(statuses):
            dt = (statuses[i + 1][0] - t) / 1e9
        else:
            dt = float(np.median(intervals)) if intervals else 0.0
        intervals.append(min(max(dt, 0.0), max_gap_s))
    status_time: Counter[str] = Counter()
    level_time: Counter[int] = Counter()
    level_max: dict[int, float] = {}
    level_seen: set[int] = set()
    episodes: list[_Episode] = []
    current: _Episode | None = None
    for (t, m), dt in zip(statuses, intervals):
        status_time[m.status] += dt
        for level, value in m.deltas.items():
            level_seen.add(int(level))
            level_max[int(level)] = max(level_max.get(int(level), 0.0), float(value))
            if value > DELTA_EPS:
                level_time[int(level)] += dt
        if m.status == Status.STOP:
            cause = f"safety: {m.stop_reason or 'stop (no reason given)'}"
            if current is None or current.cause != cause:
                if current is not None:
                    current.end_ns = t
                    episodes.append(current)
                current = _Episode(cause, t)
        elif current is not None:
            current.end_ns = t
            episodes.append(current)
            current = None
    if current is not None:
        current.end_ns = last_ns
        episodes.append(current)
    # robot-bridge stops that safety did not order (watchdog: no fresh qdot_safe)
    safety_stop_spans = [(e.start_ns, e.end_ns or last_ns) for e in episodes]
    for i, (t, mode, age) in enumerate(robot_modes):
        if mode == RobotMode.MOVING or (i == 0 and mode == RobotMode.STOPPED):
            continue
        end = robot_modes[i + 1][0] if i + 1 < len(robot_modes) else last_ns
        if any(a - 1e8 <= t <= b for a, b in safety_stop_spans):
            continue
        if mode == RobotMode.STOPPED and i > 0 and robot_modes[i - 1][1] == RobotMode.STOPPING:
            continue  # the end of the same ramp
        cause = f"robot_bridge: mode {mode}" + (f" (command age {age:.2f} s)" if age < 1e8 else " (never commanded)")
        episodes.append(_Episode(cause, t, end))
    total = sum(intervals)
    out.status_time_s = {k: float(v) for k, v in sorted(status_time.items())}
    for level in sorted(level_seen):
        out.levels.append(
            {
                "level": level,
                "time_relaxed_s": float(level_time[level]),
                "share_relaxed": float(level_time[level] / total) if total > 0 else 0.0,
                "delta_max": float(level_max.get(level, 0.0)),
            }
        )
    by_cause: dict[str, list[float]] = defaultdict(list)
    for e in sorted(episodes, key=lambda e: e.start_ns):
        duration = ((e.end_ns or last_ns) - e.start_ns) / 1e9
        by_cause[e.cause].append(duration)
        out.stop_episodes.append({"cause": e.cause, "start_s": (e.start_ns - t0) / 1e9, "duration_s": duration})
    out.stops = [
        {"cause": c, "count": len(d), "total_s": float(sum(d)), "longest_s": float(max(d))}
        for c, d in sorted(by_cause.items(), key=lambda kv: -len(kv[1]))
    ]
    if statuses:
        ts = np.array([(t - t0) / 1e9 for t, _ in statuses])
        from services.monitor.rerun_log import STATUS_CODES

        out.series["status"] = (ts, np.array([STATUS_CODES.get(m.status, -1) for _, m in statuses], dtype=float))
        for level in sorted(level_seen):
            out.series[f"delta/{level}"] = (ts, np.array([m.deltas.get(level, 0.0) for _, m in statuses]))
    out.latency_ms = _percentiles(latency)
    if lat_series:
        out.series["latency_ms"] = (
            np.array([(t - t0) / 1e9 for t, _ in lat_series]),
            np.array([v for _, v in lat_series]),
        )
    return out


def _fmt(v: float, spec: str = ".3f") -> str:
    return format(v, spec) if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def format_report(rep: Report) -> str:
    """The human-readable summary printed by ``hcbf report``."""
    lines = [f"hcbf report: {rep.path} (cell {rep.cell}, {rep.duration_s:.1f} s)"]
    if rep.truncated:
        lines.append(f"  WARNING: {rep.truncated}")
    lines.append(
        "  records: " + ", ".join(f"{k} {v} ({rep.rates_hz.get(k, 0):.0f}/s)" for k, v in sorted(rep.records.items()))
    )
    if rep.bad_records:
        lines.append("  rejected (failed validation): " + ", ".join(f"{k} {v}" for k, v in sorted(rep.bad_records.items())))
    lines.append("  min distance per body part (surface, robot spheres):")
    if not rep.body_parts:
        lines.append("    - (no body parts with a robot state before them)")
    for p in rep.body_parts:
        share = next(v for k, v in p.items() if k.startswith("share_closer_than_"))
        close = next(k for k in p if k.startswith("share_closer_than_"))[len("share_closer_than_"):]
        lines.append(
            f"    {p['name']:<16} priority {p['priority']}: d_min {_fmt(p['d_min_m'])} m at {p['d_min_at_s']:.1f} s, "
            f"closer than {close} {100 * share:.1f}% of {p['frames']} frames, filter min h {_fmt(p['filter_min_h_m'])} m"
        )
    lines.append("  relaxation per priority level:")
    if not rep.levels:
        lines.append("    - (no safety status)")
    for lv in rep.levels:
        lines.append(
            f"    level {lv['level']}: relaxed {lv['time_relaxed_s']:.2f} s ({100 * lv['share_relaxed']:.1f}%), "
            f"delta max {lv['delta_max']:.4f}"
        )
    if rep.status_time_s:
        lines.append("  time per status: " + ", ".join(f"{k} {v:.2f} s" for k, v in rep.status_time_s.items()))
    lines.append("  stops:" + (" none" if not rep.stops else ""))
    for s in rep.stops:
        lines.append(f"    {s['count']} x {s['cause']} (total {s['total_s']:.2f} s, longest {s['longest_s']:.2f} s)")
    lat = rep.latency_ms
    if lat.get("samples"):
        lines.append(
            f"  latency body_parts stamp -> qdot_safe arrival ({lat['samples']} frames): p50 {lat['p50']:.2f} ms, "
            f"p90 {lat['p90']:.2f} ms, p99 {lat['p99']:.2f} ms, max {lat['max']:.2f} ms"
        )
    else:
        lines.append("  latency: no qdot_safe computed from a recorded body-part message")
    return "\n".join(lines)


def plot_report(rep: Report, out: str | os.PathLike[str]) -> None:
    """Distances, relaxation, status and latency of the run in one PNG (needs matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - matplotlib is in the eval extra
        from shared.cli_support import MissingExtra

        raise MissingExtra("matplotlib", "eval", what="--plot") from exc
    from services.monitor.rerun_log import priority_color

    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=False)
    ax = axes[0]
    for p in rep.body_parts:
        t, v = rep.series.get(f"distance/{p['name']}", (np.zeros(0), np.zeros(0)))
        ax.plot(t, v, label=f"{p['name']} (p{p['priority']})", color=np.array(priority_color(p["priority"])) / 255)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylabel("min distance (m)")
    ax.set_title(f"{rep.path}: cell {rep.cell}")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    for lv in rep.levels:
        t, v = rep.series.get(f"delta/{lv['level']}", (np.zeros(0), np.zeros(0)))
        ax.plot(t, v, label=f"level {lv['level']}", color=np.array(priority_color(lv["level"])) / 255)
    ax.set_ylabel("delta (relaxation)")
    if rep.levels:
        ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    t, v = rep.series.get("status", (np.zeros(0), np.zeros(0)))
    ax.step(t, v, where="post")
    ax.set_yticks(range(len(STATUSES)), list(STATUSES))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("safety status")
    ax = axes[3]
    t, v = rep.series.get("latency_ms", (np.zeros(0), np.zeros(0)))
    if v.size:
        ax.hist(v, bins=50)
    ax.set_xlabel("latency body parts -> qdot_safe (ms)")
    ax.set_ylabel("frames")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
