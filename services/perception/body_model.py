"""Body model: tracked keypoints -> prioritised body-part spheres (what the safety filter avoids).

Keypoints have canonical names (:data:`KEYPOINTS`), whatever the source: the ZED's BODY_34
and the pose model's BlazePose-33 are both mapped to them. A body model (YAML, default
``body_model.yaml`` next to this file, justified in docs/perception.md) lists parts::

    parts:
      - {name: torso, keypoints: [neck, pelvis], count: 3, radius: 0.15, priority: 1}
      - {name: head, keypoints: [head], radius: 0.13, priority: 0,
         fallback: [{keypoints: [nose], radius: 0.16}, {keypoints: [neck], radius: 0.28}]}

A part of ``count`` spheres is spread along the polyline of its keypoints: sphere ``j`` sits
at the fraction ``(j + 0.5) / count`` of the way and gets ``radius + L / (2 count)`` (``L``
the measured length), so the spheres cover the capsule of radius ``radius`` around the whole
segment. Its velocity is interpolated between the keypoint velocities the same way, its age
is the oldest of its keypoints' ages and its confidence the smallest of theirs. When a
keypoint of the part is missing, the ``fallback`` entries are tried in order (a crude but
conservative stand-in: a missing head falls back to a big sphere on the neck); with none
usable the part is left out of the frame.

Names: a part of one sphere keeps its name (``head``); a part of several gets ``_0``, ``_1``...
(``torso_0``). Several people share names and are told apart by ``track_ids``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from shared.wire import DEFAULT_FRAME, BodyParts, Header

from .sources.base import SourceError
from .tracking import TrackedPerson

__all__ = ["DEFAULT_BODY_MODEL", "KEYPOINTS", "BodyModel", "BodyPart", "load_body_model"]

#: Canonical keypoint names (the tracker's skeleton; sources map theirs onto these).
KEYPOINTS: tuple[str, ...] = (
    "head", "nose", "neck", "chest", "pelvis",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand", "left_handtip", "right_handtip",
    "left_hip", "right_hip",
)

DEFAULT_BODY_MODEL = Path(__file__).with_name("body_model.yaml")
MAX_PRIORITY = 15


@dataclass(frozen=True)
class Fallback:
    keypoints: tuple[str, ...]
    radius: float


@dataclass(frozen=True)
class BodyPart:
    name: str
    keypoints: tuple[str, ...]
    radius: float
    priority: int
    count: int = 1
    fallback: tuple[Fallback, ...] = ()

    def sphere_names(self) -> list[str]:
        return [self.name] if self.count == 1 else [f"{self.name}_{j}" for j in range(self.count)]


def _num(obj: dict, key: str, where: str, lo: float, hi: float, default: float | None = None) -> float:
    v = obj.get(key, default)
    if v is None:
        raise SourceError(f"{where}.{key} is required")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise SourceError(f"{where}.{key} must be a number in [{lo}, {hi}], got {v!r}")
    return float(v)


def _kps(obj: dict, where: str, known: Sequence[str]) -> tuple[str, ...]:
    kps = obj.get("keypoints")
    if not isinstance(kps, list) or not kps or not all(isinstance(k, str) for k in kps):
        raise SourceError(f"{where}.keypoints must be a non-empty list of keypoint names")
    for k in kps:
        if k not in known:
            raise SourceError(f"{where}.keypoints: unknown keypoint {k!r}; known: {', '.join(known)}")
    return tuple(kps)


@dataclass
class BodyModel:
    parts: list[BodyPart]
    keypoints: tuple[str, ...] = KEYPOINTS
    source: str = "<built-in>"
    _index: dict[str, int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._index = {n: i for i, n in enumerate(self.keypoints)}
        names = [n for p in self.parts for n in p.sphere_names()]
        if len(set(names)) != len(names):
            raise SourceError(f"body model {self.source}: sphere names must be unique, got {names}")
        if len(names) > 256:
            raise SourceError(f"body model {self.source}: at most 256 spheres, got {len(names)}")

    @classmethod
    def from_dict(cls, data: object, source: str = "<dict>", keypoints: Sequence[str] = KEYPOINTS) -> BodyModel:
        if not isinstance(data, dict) or not isinstance(data.get("parts"), list) or not data["parts"]:
            raise SourceError(f"body model {source}: must be a mapping with a non-empty 'parts' list")
        parts = []
        for i, p in enumerate(data["parts"]):
            where = f"body model {source}: parts[{i}]"
            if not isinstance(p, dict):
                raise SourceError(f"{where} must be a mapping")
            unknown = set(p) - {"name", "keypoints", "radius", "priority", "count", "fallback"}
            if unknown:
                raise SourceError(f"{where}: unknown keys {sorted(unknown)}")
            name = p.get("name")
            if not isinstance(name, str) or not 1 <= len(name) <= 60:
                raise SourceError(f"{where}.name must be a string of 1-60 characters, got {name!r}")
            count = p.get("count", 1)
            if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 16:
                raise SourceError(f"{where}.count must be an integer in [1, 16], got {count!r}")
            prio = p.get("priority")
            if isinstance(prio, bool) or not isinstance(prio, int) or not 0 <= prio <= MAX_PRIORITY:
                raise SourceError(f"{where}.priority must be an integer in [0, {MAX_PRIORITY}], got {prio!r}")
            fallbacks = []
            for j, fb in enumerate(p.get("fallback") or []):
                fw = f"{where}.fallback[{j}]"
                if not isinstance(fb, dict):
                    raise SourceError(f"{fw} must be a mapping")
                fallbacks.append(Fallback(_kps(fb, fw, keypoints), _num(fb, "radius", fw, 0.0, 2.0)))
            parts.append(
                BodyPart(name, _kps(p, where, keypoints), _num(p, "radius", where, 0.0, 2.0), prio, count,
                         tuple(fallbacks))
            )
        return cls(parts, tuple(keypoints), source)

    @property
    def sphere_names(self) -> list[str]:
        return [n for p in self.parts for n in p.sphere_names()]

    def _place(self, kps: tuple[str, ...], count: int, radius: float, person: TrackedPerson):
        idx = [self._index[k] for k in kps]
        if not all(person.valid[i] for i in idx):
            return None
        P = person.positions[idx]
        V = person.velocities[idx]
        seg = np.linalg.norm(np.diff(P, axis=0), axis=1) if len(idx) > 1 else np.zeros(0)
        length = float(seg.sum())
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        centres, vels = [], []
        for j in range(count):
            s = (j + 0.5) / count * length
            if len(idx) == 1 or length <= 1e-9:
                w = np.full(len(idx), 1.0 / len(idx))
            else:
                m = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
                f = (s - cum[m]) / seg[m] if seg[m] > 0 else 0.0
                w = np.zeros(len(idx))
                w[m], w[m + 1] = 1.0 - f, f
            centres.append(w @ P)
            vels.append(w @ V)
        r = radius + length / (2 * count)
        age = float(np.max(person.ages_s[idx]))
        conf = float(np.min(person.confidences[idx]))
        return centres, vels, r, age, conf

    def spheres(self, stamp_ns: int, people: Sequence[TrackedPerson], *, frame: str = DEFAULT_FRAME,
                with_keypoints: bool = True) -> BodyParts:
        """The spheres of all ``people`` (keypoints attached for visualisation) in ``frame``, the
        frame the tracked points are in; ``header.seq`` is left at 0 (the service sets it)."""
        names: list[str] = []
        tracks, pos, vel, radii, prios, ages, confs = [], [], [], [], [], [], []
        kp_names: list[str] = []
        kp_pos: list[np.ndarray] = []
        for person in people:
            for part in self.parts:
                placed = self._place(part.keypoints, part.count, part.radius, person)
                if placed is None:
                    for fb in part.fallback:
                        placed = self._place(fb.keypoints, part.count, fb.radius, person)
                        if placed is not None:
                            break
                if placed is None:
                    continue
                centres, vels, r, age, conf = placed
                for name, c, v in zip(part.sphere_names(), centres, vels):
                    if not (np.isfinite(c).all() and np.isfinite(v).all()):
                        continue  # never a non-finite sphere
                    names.append(name)
                    tracks.append(person.track_id)
                    pos.append(c)
                    vel.append(v)
                    radii.append(r)
                    prios.append(part.priority)
                    ages.append(age)
                    confs.append(conf)
            if with_keypoints:
                for i, n in enumerate(self.keypoints):
                    if person.valid[i] and len(kp_names) < 256:
                        kp_names.append(n if len(people) == 1 else f"{person.track_id}:{n}"[:64])
                        kp_pos.append(person.positions[i])
        k = len(names)
        return BodyParts(
            header=Header(stamp_ns=int(stamp_ns), seq=0, frame=frame),
            names=names,
            track_ids=np.array(tracks, dtype=np.int64),
            positions=np.array(pos, dtype=np.float64).reshape(k, 3),
            velocities=np.array(vel, dtype=np.float64).reshape(k, 3),
            radii=np.array(radii, dtype=np.float64),
            priorities=np.array(prios, dtype=np.int64),
            ages_s=np.clip(np.array(ages, dtype=np.float64), 0.0, None),
            confidences=np.clip(np.array(confs, dtype=np.float64), 0.0, 1.0),
            keypoints=np.array(kp_pos, dtype=np.float64).reshape(-1, 3),
            keypoint_names=kp_names,
        )


def load_body_model(path: str | Path | None = None) -> BodyModel:
    """The body model in ``path`` (YAML or JSON); ``None`` or ``""``: the default one."""
    p = Path(path) if path else DEFAULT_BODY_MODEL
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SourceError(f"body_model: cannot read {str(p)!r}: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise SourceError(f"body_model: {str(p)!r} is not valid YAML: {exc}") from exc
    return BodyModel.from_dict(data, p.name)
