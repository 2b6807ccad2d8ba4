"""``replay``: play back recorded body parts with their original timing.

Input files:

* a bus recording (``shared.recording``, MCAP, e.g. from ``hcbf record``): the ``body_parts``
  records of the recording's cell are played back; other keys are ignored. Payloads are
  decoded and validated like any subscriber would; records that fail are skipped (counted
  in ``bad_records``, logged once).
* a JSON Lines file (``*.jsonl`` / ``*.ndjson``), handy for hand-written or converted
  trajectories, one object per line (blank lines and ``#`` comments are skipped)::

      {"t": 0.0, "parts": [{"name": "head", "position": [0.6, 0.1, 0.9], "radius": 0.12,
                            "priority": 0},
                           {"name": "right_hand", "position": [0.5, -0.2, 0.5], "radius": 0.08,
                            "priority": 1, "velocity": [0, 0.1, 0], "track_id": 0,
                            "confidence": 0.9}],
       "keypoints": {"nose": [0.62, 0.1, 0.9]}}

  ``t`` (s, non-decreasing) is the time of the line; ``velocity`` defaults to the finite
  difference of the same part's position with the previous line (zero on its first line),
  ``track_id`` to 0, ``confidence`` to 1, ``priority`` to 0, ``keypoints`` to none.

Timing: frame ``i`` is due ``(t_i - t_0) / speed`` after the first read, where ``t_i`` is the
record's receive time (``recv_ns``: the timeline the subscribers saw, jitter included) or the
line's ``t``. Each read returns the newest frame that is due and not yet returned: if the
service polls slower than the recording's rate, the frames in between are skipped (counted
in ``skipped``) rather than played late, so the timing stays right. At the end the source
returns ``None`` (the service goes stale) unless ``loop``: then it starts over, one median
frame interval after the last frame.

Frame: a recording's messages keep the ``header.frame`` they were recorded with; a JSON Lines
file's are in the frame the source is given (the service's configured frame).

Stamps: each frame is re-stamped with the wall-clock time it is played (``header.stamp_ns``
= now), while positions, velocities, radii, priorities, ages and confidences are kept.
Downstream, the safety filter judges staleness and latency from ``stamp_ns``; the original
stamps (minutes or days old) would make every replayed frame stale at once. The replayed
person is "captured now" from the filter's point of view.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from shared.recording import RecordingError, open_recording
from shared.wire import DEFAULT_FRAME, BodyParts, Header, Keys, RobotState, WireError, decode

from .base import BodyPartSource, Clock, SourceError

__all__ = ["ReplaySource", "load_jsonl", "load_recording_frames"]

log = logging.getLogger(__name__)

JSONL_SUFFIXES = (".jsonl", ".ndjson")
#: Gap before starting over for a single-frame recording (none to take a median from).
SINGLE_FRAME_PERIOD_NS = 16_666_667


def load_recording_frames(path: str | Path) -> tuple[list[tuple[int, BodyParts]], int]:
    """``([(recv_ns, message), ...], bad_records)`` of the body_parts records of a recording."""
    try:
        rec = open_recording(path)
    except RecordingError as exc:
        raise SourceError(f"replay_path: {exc}") from exc
    except OSError as exc:
        raise SourceError(f"replay_path: cannot read {str(path)!r}: {exc.strerror or exc}") from exc
    key = Keys(rec.header.cell).body_parts if _valid_cell(rec.header.cell) else None
    frames: list[tuple[int, BodyParts]] = []
    bad = 0
    first_error: WireError | None = None
    try:
        with rec:
            for r in rec:
                if r.key != key:
                    continue
                try:
                    msg = decode(r.payload, BodyParts)
                except WireError as exc:
                    bad += 1
                    first_error = first_error or exc
                    continue
                frames.append((r.recv_ns, msg))
    except RecordingError as exc:
        raise SourceError(f"replay_path: {exc}") from exc
    if bad:
        log.warning("replay %s: skipped %d body_parts records that fail validation (first: %s)", path, bad, first_error)
    if not frames:
        raise SourceError(f"replay_path: {path} holds no valid body_parts records for cell {rec.header.cell!r} ({key})")
    return frames, bad


def _valid_cell(cell: str) -> bool:
    try:
        Keys(cell)
    except ValueError:
        return False
    return True


def _vec3(value: Any, where: str) -> np.ndarray:
    ok = isinstance(value, list) and all(type(v) in (int, float) for v in value)
    arr = np.asarray(value, dtype=np.float64) if ok else None
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise SourceError(f"{where} must be 3 finite numbers, got {value!r}")
    return arr


def _number(obj: dict, key: str, where: str, default: float | None, lo: float, hi: float = math.inf) -> float:
    value = obj.get(key, default)
    if value is None:
        raise SourceError(f"{where}.{key} is required")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
        raise SourceError(f"{where}.{key} must be a number in [{lo}, {hi}], got {value!r}")
    return float(value)


def _integer(obj: dict, key: str, where: str, default: int, lo: int, hi: int) -> int:
    value = obj.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise SourceError(f"{where}.{key} must be an integer in [{lo}, {hi}], got {value!r}")
    return value


def load_jsonl(path: str | Path, frame: str = DEFAULT_FRAME) -> list[tuple[int, BodyParts]]:
    """``[(t_ns, message), ...]`` from a JSON Lines body-parts file (format in the module doc),
    the positions in ``frame``."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"replay_path: cannot read {str(p)!r}: {exc}") from exc
    frames: list[tuple[int, BodyParts]] = []
    previous: dict[tuple[int, str], tuple[float, np.ndarray]] = {}
    last_t = -math.inf
    for lineno, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        where = f"{p.name} line {lineno}"
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SourceError(f"{where}: not JSON: {exc}") from None
        if not isinstance(obj, dict):
            raise SourceError(f"{where}: must be a JSON object")
        t = _number(obj, "t", where, None, 0.0)
        if t < last_t:
            raise SourceError(f"{where}.t must not decrease ({t} < {last_t})")
        parts = obj.get("parts", [])
        if not isinstance(parts, list):
            raise SourceError(f"{where}.parts must be a list")
        names, tracks, pos, vel, radii, prios, confs = [], [], [], [], [], [], []
        current: dict[tuple[int, str], tuple[float, np.ndarray]] = {}
        for i, part in enumerate(parts):
            pw = f"{where}.parts[{i}]"
            if not isinstance(part, dict):
                raise SourceError(f"{pw} must be an object")
            name = part.get("name")
            if not isinstance(name, str) or not 1 <= len(name) <= 64:
                raise SourceError(f"{pw}.name must be a string of 1-64 characters, got {name!r}")
            track = _integer(part, "track_id", pw, 0, -1, 2**62)
            p_i = _vec3(part.get("position"), f"{pw}.position")
            if "velocity" in part:
                v_i = _vec3(part["velocity"], f"{pw}.velocity")
            else:
                prev = previous.get((track, name))
                v_i = (p_i - prev[1]) / (t - prev[0]) if prev is not None and t > prev[0] else np.zeros(3)
            current[(track, name)] = (t, p_i)
            names.append(name)
            tracks.append(track)
            pos.append(p_i)
            vel.append(v_i)
            radii.append(_number(part, "radius", pw, None, 0.0))
            prios.append(_integer(part, "priority", pw, 0, 0, 15))
            confs.append(_number(part, "confidence", pw, 1.0, 0.0, 1.0))
        previous.update(current)
        kp_names: list[str] = []
        keypoints = np.zeros((0, 3))
        raw_kp = obj.get("keypoints")
        if raw_kp:
            if not isinstance(raw_kp, dict):
                raise SourceError(f"{where}.keypoints must be an object name -> [x, y, z]")
            kp_names = [str(n) for n in raw_kp]
            keypoints = np.array([_vec3(v, f"{where}.keypoints.{n}") for n, v in raw_kp.items()])
        k = len(names)
        msg = BodyParts(
            header=Header(stamp_ns=0, seq=0, frame=frame),
            names=names,
            track_ids=np.array(tracks, dtype=np.int64),
            positions=np.array(pos, dtype=np.float64).reshape(k, 3),
            velocities=np.array(vel, dtype=np.float64).reshape(k, 3),
            radii=np.array(radii, dtype=np.float64),
            priorities=np.array(prios, dtype=np.int64),
            ages_s=np.zeros(k),
            confidences=np.array(confs, dtype=np.float64),
            keypoints=keypoints,
            keypoint_names=kp_names,
        )
        frames.append((int(round(t * 1e9)), msg))
        last_t = t
    if not frames:
        raise SourceError(f"replay_path: {p} holds no frames")
    return frames


class ReplaySource(BodyPartSource):
    """Plays a recording (or JSON Lines file) back in real time, scaled by ``speed``."""

    name = "replay"

    def __init__(
        self,
        path: str | Path,
        speed: float = 1.0,
        loop: bool = False,
        *,
        clock: Clock = time.time_ns,
        frame: str = DEFAULT_FRAME,
    ) -> None:
        super().__init__(clock, frame=frame)
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
            raise SourceError(f"replay_speed must be a finite number > 0, got {speed!r}")
        self.path = Path(path)
        self.speed = float(speed)
        self.loop = bool(loop)
        self.frames: list[BodyParts] = []
        self.offsets_ns = np.zeros(0, dtype=np.int64)  # recording time of each frame since the first
        self.period_ns = 0  # one loop: last offset + one median interval
        self.bad_records = 0
        self.played = 0
        self.skipped = 0
        self.passes = 0
        self._next = 0  # index of the first frame not yet played in this pass
        self._base_ns: int | None = None  # monotonic time of offset 0 of the current pass
        self._load()  # here, not in start(): a bad file fails before the bus is opened

    def _load(self) -> None:
        if self.path.suffix.lower() in JSONL_SUFFIXES:
            timed = load_jsonl(self.path, self.frame)
        else:
            timed, self.bad_records = load_recording_frames(self.path)
        times = np.array([t for t, _ in timed], dtype=np.int64)
        # A recording is in receive order; a clock step backwards must not reorder playback.
        offsets = np.maximum.accumulate(times - times[0])
        self.frames = [f for _, f in timed]
        self.offsets_ns = offsets
        gaps = np.diff(offsets)
        gap = int(np.median(gaps)) if len(gaps) else SINGLE_FRAME_PERIOD_NS
        self.period_ns = int(offsets[-1]) + max(gap, 1)

    def start(self) -> None:
        """(Re)start playback from the first frame; the first read after this plays it."""
        self._next = 0
        self._base_ns = None
        self.passes = 0

    @property
    def duration_s(self) -> float:
        return float(self.offsets_ns[-1]) / 1e9 if len(self.offsets_ns) else 0.0

    @property
    def finished(self) -> bool:
        return bool(self.frames) and not self.loop and self._next >= len(self.frames)

    def read(self, now_ns: int, robot_state: RobotState | None) -> BodyParts | None:
        n = len(self.frames)
        if self._base_ns is None:
            self._base_ns = now_ns
        position = (now_ns - self._base_ns) * self.speed  # recording time now, ns
        if self.loop and position >= self.period_ns:  # this pass is over: start the next one
            if position >= 2 * self.period_ns:  # stalled for more than a pass: restart now
                self._base_ns, position = now_ns, 0.0
            else:
                self._base_ns += int(round(self.period_ns / self.speed))
                position -= self.period_ns
            self.skipped += n - self._next
            self._next = 0
            self.passes += 1
        if self._next >= n:
            return None
        j = int(np.searchsorted(self.offsets_ns, position, side="right")) - 1
        if j < self._next:
            return None
        self.skipped += j - self._next
        self._next = j + 1
        self.played += 1
        msg = self.frames[j]
        return replace(msg, header=replace(msg.header, stamp_ns=self.clock()))

    @property
    def fps(self) -> float:
        n = len(self.frames)
        return (n - 1) / self.duration_s * self.speed if n > 1 and self.duration_s > 0 else 0.0

    @property
    def detail(self) -> str:
        state = "finished" if self.finished else f"frame {self._next}/{len(self.frames)}"
        extra = f", {self.skipped} skipped" if self.skipped else ""
        extra += f", {self.bad_records} bad records" if self.bad_records else ""
        return (
            f"replay {self.path.name}: {len(self.frames)} frames over {self.duration_s:.2f} s, "
            f"speed x{self.speed:g}, loop {'on' if self.loop else 'off'}, {state}, pass {self.passes + 1}{extra}"
        )
