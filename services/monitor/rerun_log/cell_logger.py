"""One cell's robot, person, commands and safety diagnostics as rerun entities.

The entity paths and the cost of logging are described in :mod:`services.monitor.rerun_log`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin
import rerun as rr
from rerun.urdf import UrdfTree

from shared.robot.model import RobotModel
from shared.wire import RobotMode, Status

from ..skeleton import skeleton_strips
from .colors import _ARM_COLOR, _PERF_COLOR, _SAFE_COLOR, h_colors, priority_color
from .columns import _SceneColumns, _Series
from .quaternions import _rows_to_quat, _z_to

__all__ = ["STATUS_CODES", "CellLogger"]

TIMELINE = "time"

#: Safety status -> the value plotted on ``timeseries/safety/status``.
STATUS_CODES: dict[str, int] = {s.value: code for code, s in enumerate(Status)}  # ok 0 .. hold 5


def _part(name: str) -> str:
    return rr.escape_entity_path_part(str(name))


@dataclass
class _Parts:
    names: list[str]
    positions: np.ndarray
    radii: np.ndarray
    priorities: np.ndarray


class CellLogger:
    """Logs one cell's robot, person, commands and safety diagnostics to a recording stream.

    Times are integer nanoseconds: wall-clock (``time_kind="timestamp"``, the monitor) or
    since the start of a run (``"duration"``, the simulation), all on the timeline ``time``.
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        *,
        model: RobotModel | None = None,
        time_kind: Literal["timestamp", "duration"] = "timestamp",
        scene_hz: float = 20.0,
        epsilon: float = 0.0,
        h_safe: float = 0.25,
        urdf_path: str | Path | None = None,
        log_static: bool = True,
    ) -> None:
        if time_kind not in ("timestamp", "duration"):
            raise ValueError(f"time_kind must be 'timestamp' or 'duration', got {time_kind!r}")
        if not (math.isfinite(scene_hz) and scene_hz > 0):
            raise ValueError(f"scene_hz must be > 0, got {scene_hz!r}")
        self.rec = rec
        self.model = model if model is not None else RobotModel()
        self.urdf_path = Path(urdf_path) if urdf_path is not None else self.model.urdf_path
        self.time_kind = time_kind
        self.scene_period_ns = int(1e9 / scene_hz)
        self.epsilon = float(epsilon)
        self.h_safe = float(h_safe)
        self._series: dict[str, _Series] = {}
        self._vectors: dict[tuple[str, ...], _Series] = {}
        self._styled: set[str] = set()
        self._tf_times: list[int] = []
        self._tf_q: list[np.ndarray] = []
        self._scene: dict[str, _SceneColumns] = {
            "world/robot/links": _SceneColumns(rr.LineStrips3D),
            "world/robot/ee": _SceneColumns(rr.Points3D),
            "world/robot/target": _SceneColumns(rr.Points3D),
            "world/robot/spheres": _SceneColumns(rr.Ellipsoids3D),
            "world/robot/capsules": _SceneColumns(rr.Capsules3D),
            "world/robot/boxes": _SceneColumns(rr.Boxes3D),
            "world/person/margins": _SceneColumns(rr.Ellipsoids3D),
            "world/person/parts": _SceneColumns(rr.Ellipsoids3D),
            "world/person/velocity": _SceneColumns(rr.Arrows3D),
            "world/person/keypoints": _SceneColumns(rr.Points3D),
            "world/person/skeleton": _SceneColumns(rr.LineStrips3D),
        }
        self._qdot_entities: dict[tuple[str, int], tuple[str, ...]] = {}
        self._next_scene: dict[str, int] = {}  # scene part -> time the next frame is due
        self._kin = None
        self._parts: _Parts | None = None
        self._p_des: np.ndarray | None = None
        self._had_keypoints = False
        self._margins: dict[str, float] = {}  # body part -> separation margin used by the filter
        self._last_text: dict[str, str] = {}
        self.samples = 0  # time-series samples buffered so far
        self._pending = 0
        self.scene_frames = {"robot": 0, "person": 0}
        tree = UrdfTree.from_file_path(self.urdf_path)
        self._joints = [j for j in tree.joints() if j.joint_type in ("revolute", "continuous", "prismatic")]
        if len(self._joints) != self.model.n:
            raise ValueError(f"{self.urdf_path}: {len(self._joints)} movable joints, the model has {self.model.n}")
        self._link_names = [j.child_link for j in self._joints]
        self._root_link = self._joints[0].parent_link if self._joints else "base"
        if log_static:
            self.log_static()

    # ------------------------------------------------------------------------- time
    def _set_time(self, t_ns: int) -> None:
        if self.time_kind == "timestamp":
            self.rec.set_time(TIMELINE, timestamp=np.datetime64(int(t_ns), "ns"))
        else:
            self.rec.set_time(TIMELINE, duration=np.timedelta64(int(t_ns), "ns"))

    def _time_column(self, times: Sequence[int]) -> rr.TimeColumn:
        arr = np.asarray(times, dtype=np.int64)
        if self.time_kind == "timestamp":
            return rr.TimeColumn(TIMELINE, timestamp=arr.astype("datetime64[ns]"))
        return rr.TimeColumn(TIMELINE, duration=arr.astype("timedelta64[ns]"))

    def _due(self, part: str, t_ns: int) -> bool:
        """Decimation to ``scene_hz`` on the data's own clock, at the right average rate.

        Frames are due every ``scene_period_ns``; an input slower than that logs every
        sample, a jump backwards (clock step, replay restarting) resets the schedule.
        """
        period = self.scene_period_ns
        due = self._next_scene.get(part)
        if due is not None and t_ns < due and due - t_ns <= 2 * period:
            return False
        if due is None or t_ns - due >= period or due - t_ns > 2 * period:
            due = t_ns
        self._next_scene[part] = due + period
        if part != "target":
            self.scene_frames[part] = self.scene_frames.get(part, 0) + 1
        return True

    # ----------------------------------------------------------------------- static
    def log_static(self) -> None:
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # The URDF (frames fr3_link0.. with their static joint offsets; this model has no meshes),
        # attached to the scene's frame so robot, spheres and person share the base frame.
        rec.log_file_from_path(self.urdf_path, entity_path_prefix="world/robot/urdf", static=True)
        rec.log(
            "world/robot/base",
            rr.Transform3D(translation=[0.0, 0.0, 0.0], parent_frame="tf#/world", child_frame=self._root_link),
            static=True,
        )
        for link in [self._root_link, *self._link_names]:
            rec.log(
                f"world/robot/frames/{_part(link)}",
                rr.CoordinateFrame(link),
                rr.TransformAxes3D(0.06),
                static=True,
            )
        # What never changes per entity is logged once (static data shadows temporal data of
        # the same component, so only components that are never logged per frame).
        wire = rr.components.FillMode.TransparentFillMajorWireframe
        rec.log("world/robot/links", rr.LineStrips3D.from_fields(radii=0.012, colors=[_ARM_COLOR]), static=True)
        rec.log("world/robot/ee", rr.Points3D.from_fields(radii=0.02, colors=[(250, 250, 250)]), static=True)
        rec.log("world/robot/target", rr.Points3D.from_fields(radii=0.012, colors=[_PERF_COLOR]), static=True)
        rec.log("world/robot/spheres", rr.Ellipsoids3D.from_fields(fill_mode=wire, show_labels=False), static=True)
        rec.log("world/person/parts", rr.Ellipsoids3D.from_fields(fill_mode=wire), static=True)
        rec.log("world/person/velocity", rr.Arrows3D.from_fields(radii=0.005), static=True)
        rec.log("world/person/keypoints", rr.Points3D.from_fields(radii=0.012, colors=[(255, 255, 255)]), static=True)
        rec.log("world/person/skeleton", rr.LineStrips3D.from_fields(radii=0.006, colors=[(220, 220, 220)]), static=True)
        for j in range(1, self.model.n + 1):
            self._style(f"timeseries/qdot/joint{j}/perf", f"joint {j} qdot_perf", _PERF_COLOR)
            self._style(f"timeseries/qdot/joint{j}/safe", f"joint {j} qdot_safe", _SAFE_COLOR)
        self._style("timeseries/safety/status", "status (0 ok 1 relaxed 2 degraded 3 infeasible 4 stop 5 hold)")

    def _style(self, entity: str, name: str, color: tuple[int, int, int] | None = None) -> None:
        if entity in self._styled:
            return
        self._styled.add(entity)
        self.rec.log(entity, rr.SeriesLines(names=[name], colors=[color] if color else None), static=True)

    # ----------------------------------------------------------------------- series
    def scalar(self, entity: str, t_ns: int, value: float, *, name: str | None = None,
               color: tuple[int, int, int] | None = None) -> None:
        """Buffer one time-series sample (sent on :meth:`flush`). Non-finite values are skipped."""
        value = float(value)
        if not math.isfinite(value):
            return
        if entity not in self._styled:
            self._style(entity, name or entity.rsplit("/", 1)[-1], color)
        s = self._series.get(entity)
        if s is None:
            s = self._series[entity] = _Series()
        s.times.append(int(t_ns))
        s.values.append(value)
        self.samples += 1
        self._pending += 1

    def vector(self, entities: tuple[str, ...], t_ns: int, values: np.ndarray) -> None:
        """Buffer one sample of several series at once (one entity per element, e.g. joints)."""
        v = np.asarray(values, dtype=float).ravel()
        if len(v) != len(entities):
            raise ValueError(f"{len(v)} values for {len(entities)} series")
        s = self._vectors.get(entities)
        if s is None:
            for e in entities:
                if e not in self._styled:
                    self._style(e, e.rsplit("/", 1)[-1])
            s = self._vectors[entities] = _Series()
        s.times.append(int(t_ns))
        s.values.append(v)
        self.samples += len(v)
        self._pending += len(v)

    def pending(self) -> int:
        """Samples buffered since the last :meth:`flush`."""
        return self._pending + len(self._tf_times)

    def flush(self) -> None:
        """Send the buffered time series and joint transforms as columns."""
        for entity, s in self._series.items():
            if not s.times:
                continue
            self.rec.send_columns(
                entity, indexes=[self._time_column(s.times)], columns=rr.Scalars.columns(scalars=np.asarray(s.values))
            )
            s.times.clear()
            s.values.clear()
        for entities, s in self._vectors.items():
            if not s.times:
                continue
            rows = np.array(s.values)
            finite = np.isfinite(rows)
            index = self._time_column(s.times)
            for j, entity in enumerate(entities):
                col = rows[:, j]
                if finite[:, j].all():
                    self.rec.send_columns(entity, indexes=[index], columns=rr.Scalars.columns(scalars=col))
                elif finite[:, j].any():
                    keep = finite[:, j]
                    self.rec.send_columns(
                        entity,
                        indexes=[self._time_column(np.asarray(s.times)[keep])],
                        columns=rr.Scalars.columns(scalars=col[keep]),
                    )
            s.times.clear()
            s.values.clear()
        self._pending = 0
        for entity, scene in self._scene.items():
            if scene.times:
                self.rec.send_columns(entity, indexes=[self._time_column(scene.times)], columns=scene.columns())
                scene.clear()
        if self._tf_times:
            q = np.array(self._tf_q)
            index = self._time_column(self._tf_times)
            for j, joint in enumerate(self._joints):
                self.rec.send_columns(
                    "world/robot/joint_transforms",
                    indexes=[index],
                    columns=joint.compute_transform_columns(q[:, j].tolist(), clamp=False),
                )
            self._tf_times.clear()
            self._tf_q.clear()

    def text(self, entity: str, t_ns: int, message: str, level: str = "INFO", *, dedupe: bool = True) -> None:
        """A text event (logged at once); repeated identical messages are skipped."""
        if dedupe and self._last_text.get(entity) == message:
            return
        self._last_text[entity] = message
        self._set_time(t_ns)
        self.rec.log(entity, rr.TextLog(message, level=level))

    # ------------------------------------------------------------------------ robot
    def robot_state(self, t_ns: int, q: np.ndarray, *, ee: np.ndarray | None = None, mode: str | None = None) -> None:
        """Robot configuration: kinematics for distances always, the 3D scene at ``scene_hz``."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.n,) or not np.all(np.isfinite(q)):
            return
        self._kin = kin = self.model.compute(q)
        if mode is not None:
            self.text("log/robot", t_ns, f"robot mode {mode}", "INFO" if mode == RobotMode.MOVING else "WARN")
        if not self._due("robot", t_ns):
            return
        self._tf_times.append(int(t_ns))
        self._tf_q.append(q.copy())
        ee_pos = kin.ee_position if ee is None else np.asarray(ee, dtype=float)
        # compute() takes the joint poses from a kernel and leaves Pinocchio's data alone.
        pin.forwardKinematics(self.model.model, self.model.data, q)
        oMi = self.model.data.oMi
        chain = [np.zeros(3)] + [np.array(oMi[i].translation) for i in range(1, self.model.model.njoints)] + [ee_pos]
        h = self.sphere_h()
        scene = self._scene
        scene["world/robot/links"].add(t_ns, 1, strips=[np.array(chain)])
        scene["world/robot/ee"].add(t_ns, 1, positions=ee_pos.reshape(1, 3))
        m = len(kin.sphere_positions)
        if m:
            labels = np.array([f"{n} h={v:.2f}" if math.isfinite(v) else n for n, v in zip(self.model.sphere_names, h)])
            colors = h_colors(h, self.h_safe)
            g = kin.geometry
            kind = g.kind if g is not None else np.zeros(m, dtype=int)
            sph, cap, box = kind == 0, kind == 1, kind == 2
            if sph.any() or not (cap.any() or box.any()):
                scene["world/robot/spheres"].add(
                    t_ns, int(sph.sum()), centers=kin.sphere_positions[sph].copy(),
                    half_sizes=np.repeat(kin.sphere_radii[sph, None], 3, axis=1), colors=colors[sph],
                    labels=list(labels[sph]),
                )
            if cap.any():
                axis = g.b[cap] - g.a[cap]
                scene["world/robot/capsules"].add(
                    t_ns, int(cap.sum()), translations=g.a[cap].copy(), quaternions=_z_to(axis),
                    lengths=np.linalg.norm(axis, axis=1), radii=g.radius[cap], colors=colors[cap],
                    labels=list(labels[cap]),
                )
            if box.any():
                scene["world/robot/boxes"].add(
                    t_ns, int(box.sum()), centers=g.a[box].copy(), half_sizes=g.half[box].copy(),
                    quaternions=_rows_to_quat(g.axes[box]), colors=colors[box], labels=list(labels[box]),
                )
        self._pending += 1

    def _surface(self) -> np.ndarray | None:
        """(parts, primitives) surface distance between body parts and the barrier geometry."""
        kin, parts = self._kin, self._parts
        if kin is None or parts is None or not len(parts.names) or not len(kin.sphere_positions):
            return None
        if kin.geometry is not None:
            return kin.geometry.surface_distance(parts.positions, parts.radii)
        d = np.linalg.norm(kin.sphere_positions[None, :, :] - parts.positions[:, None, :], axis=2)
        return d - kin.sphere_radii[None, :] - parts.radii[:, None]

    def sphere_h(self) -> np.ndarray:
        """Smallest barrier value per robot primitive against the newest body parts (inf if none)."""
        kin = self._kin
        if kin is None:
            return np.zeros(0)
        d = self._surface()
        if d is None:
            return np.full(len(kin.sphere_positions), np.inf)
        return (d - self.epsilon).min(axis=0)

    def part_distances(self) -> np.ndarray:
        """Smallest surface distance per body part to the barrier geometry (empty if unknown)."""
        d = self._surface()
        return np.zeros(0) if d is None else d.min(axis=1)

    # ----------------------------------------------------------------------- person
    def body_parts(
        self,
        t_ns: int,
        names: Sequence[str],
        positions: np.ndarray,
        velocities: np.ndarray,
        radii: np.ndarray,
        priorities: Sequence[int],
        *,
        keypoints: np.ndarray | None = None,
        keypoint_names: Sequence[str] | None = None,
        track_ids: Sequence[int] | None = None,
    ) -> None:
        """The person: distances per part every call, the 3D scene at ``scene_hz``."""
        names = [str(n) for n in names]
        k = len(names)
        positions = np.asarray(positions, dtype=float).reshape(k, 3)
        velocities = np.asarray(velocities, dtype=float).reshape(k, 3)
        radii = np.asarray(radii, dtype=float).reshape(k)
        prio = np.asarray(priorities, dtype=int).reshape(k)
        self._parts = _Parts(names, positions, radii, prio)
        for name, level, dist in zip(names, prio.tolist(), self.part_distances().tolist()):
            self.scalar(f"timeseries/distance/{_part(name)}", t_ns, dist, name=f"{name} (priority {level})",
                        color=priority_color(level))
        if not self._due("person", t_ns):
            return
        scene = self._scene
        colors = np.array([priority_color(p) for p in prio.tolist()], dtype=np.uint8).reshape(k, 3)
        scene["world/person/parts"].add(
            t_ns,
            k,
            centers=positions.copy(),
            half_sizes=np.repeat(radii[:, None], 3, axis=1),
            colors=colors,
            labels=[f"{n} (p{p})" for n, p in zip(names, prio.tolist())],
        )
        scene["world/person/velocity"].add(t_ns, k, origins=positions.copy(), vectors=velocities.copy(), colors=colors)
        margin = np.array([self._margins.get(n, 0.0) for n in names], dtype=float)
        shown = margin > 0
        scene["world/person/margins"].add(
            t_ns, int(shown.sum()), centers=positions[shown].copy(),
            half_sizes=np.repeat((radii + margin)[shown, None], 3, axis=1), colors=colors[shown],
            labels=[f"{n} +{v * 100:.0f} cm" for n, v in zip(np.array(names)[shown], margin[shown])],
        )
        groups = list(track_ids) if track_ids is not None else None
        if keypoints is not None and keypoint_names and len(keypoint_names):
            kp = np.asarray(keypoints, dtype=float).reshape(-1, 3)
            scene["world/person/keypoints"].add(t_ns, len(kp), positions=kp.copy())
            self._had_keypoints = True
            strips = skeleton_strips(list(keypoint_names), kp)
        else:
            if self._had_keypoints:  # clear the last ones instead of leaving them standing
                scene["world/person/keypoints"].add(t_ns, 0, positions=np.zeros((0, 3)))
            strips = skeleton_strips(names, positions, groups)
        scene["world/person/skeleton"].add(t_ns, len(strips), strips=strips)
        self._pending += 1

    # --------------------------------------------------------------------- commands
    def command(self, t_ns: int, source: str, qdot: np.ndarray, *, p_des: np.ndarray | None = None) -> None:
        """A joint-velocity command: ``source`` "controller" (qdot_perf) or "safety" (qdot_safe)."""
        which = "perf" if source == "controller" else "safe"
        qdot = np.asarray(qdot, dtype=float).ravel()
        entities = self._qdot_entities.get((which, len(qdot)))
        if entities is None:
            entities = tuple(f"timeseries/qdot/joint{j}/{which}" for j in range(1, len(qdot) + 1))
            self._qdot_entities[(which, len(qdot))] = entities
        self.vector(entities, t_ns, qdot)
        if p_des is not None and source == "controller":
            p = np.asarray(p_des, dtype=float)
            self._p_des = p
            if self._kin is not None:
                self.scalar("timeseries/tracking_error_m", t_ns, float(np.linalg.norm(self._kin.ee_position - p)),
                            name="|ee - p_des| (m)")
            if self._due("target", t_ns):
                self._scene["world/robot/target"].add(t_ns, 1, positions=p.reshape(1, 3))

    # ----------------------------------------------------------------------- safety
    def safety_status(
        self,
        t_ns: int,
        status: str,
        *,
        deltas: Mapping[int, float] | None = None,
        min_h: Mapping[str, float] | None = None,
        solve_us: float | None = None,
        iterations: int | None = None,
        stale: Mapping[str, bool] | None = None,
        bad_messages: Mapping[str, int] | None = None,
        stop_reason: str = "",
        mode: str = "",
        margins: Mapping[str, float] | None = None,
    ) -> None:
        self.scalar("timeseries/safety/status", t_ns, STATUS_CODES.get(status, -1))
        if margins is not None:
            self._margins = dict(margins)
            for name, value in margins.items():
                self.scalar(f"timeseries/margin/{_part(name)}", t_ns, value, name=f"margin {name} (m)")
        for level, value in sorted((deltas or {}).items()):
            self.scalar(f"timeseries/delta/level{int(level)}", t_ns, value, name=f"delta level {int(level)}",
                        color=priority_color(int(level)))
        for name, value in (min_h or {}).items():
            self.scalar(f"timeseries/min_h/{_part(name)}", t_ns, value, name=f"min h {name}")
        if solve_us is not None:
            self.scalar("timeseries/safety/solve_us", t_ns, solve_us, name="filter us")
        if iterations is not None:
            self.scalar("timeseries/safety/iterations", t_ns, iterations, name="QP iterations")
        for name, value in (stale or {}).items():
            self.scalar(f"timeseries/stale/{_part(name)}", t_ns, 1.0 if value else 0.0, name=f"{name} stale")
        for name, value in (bad_messages or {}).items():
            self.scalar(f"timeseries/bad_messages/safety/{_part(name)}", t_ns, value, name=f"safety: bad {name}")
        level = {Status.OK: "INFO", Status.RELAXED: "INFO", Status.HOLD: "INFO", Status.DEGRADED: "WARN"}.get(status, "ERROR")
        text = f"safety {mode + ' ' if mode else ''}{status}" + (f": {stop_reason}" if stop_reason else "")
        self.text("log/safety", t_ns, text, level)

    def perception_status(self, t_ns: int, *, source: str, fps: float, stale: bool, people: int,
                          bad_frames: int = 0, detail: str = "") -> None:
        self.scalar("timeseries/perception/fps", t_ns, fps, name="perception fps")
        if bad_frames:
            self.scalar("timeseries/bad_messages/perception/frames", t_ns, bad_frames, name="perception: bad frames")
        state = f"perception {source}: {'STALE' if stale else 'ok'}, {people} people"
        self.text("log/perception", t_ns, state, "WARN" if stale else "INFO")

    def latency(self, t_ns: int, latency_ms: float) -> None:
        self.scalar("timeseries/latency_ms", t_ns, latency_ms, name="body parts -> qdot_safe (ms)")

    def rates(self, t_ns: int, rates: Mapping[str, float]) -> None:
        for name, value in rates.items():
            self.scalar(f"timeseries/rate_hz/{_part(name)}", t_ns, value, name=f"{name} Hz")

    def bad_messages(self, t_ns: int, counts: Mapping[str, int], who: str = "monitor") -> None:
        for name, value in counts.items():
            self.scalar(f"timeseries/bad_messages/{who}/{_part(name)}", t_ns, value, name=f"{who}: bad {name}")

    def monitor_backlog(self, t_ns: int, *, dropped: int, queued: int) -> None:
        self.scalar("timeseries/monitor/dropped", t_ns, dropped, name="dropped by the monitor")
        self.scalar("timeseries/monitor/queue", t_ns, queued, name="monitor queue depth")

    def close(self, timeout_s: float = 10.0) -> None:
        """Flush everything and close the sinks."""
        self.flush()
        try:
            self.rec.flush(timeout_sec=timeout_s)
        finally:
            self.rec.disconnect()
