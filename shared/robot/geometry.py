"""The robot's barrier geometry: primitives rigidly attached to its links, as data.

A *collision model* is a list of primitives, each in the frame of one URDF link
(``fr3_link0`` ... ``fr3_link7``, ``fr3_hand``) or of the ``tool`` (the flange frame
``fr3_flange``: a user's gripper or payload is given from the flange)::

    sphere   center c, radius r             the points within r of c
    capsule  segment a-b, radius r          the points within r of the segment [a, b]
    box      center c, half_extents e,      the points x with |u_k . (x - c)| <= e_k for the
             axes u (3 rows, unit, orthogonal)   three axes u_k (no rounding radius)

The shipped models live in ``collision_models.yaml`` beside this file (presets ``paper``,
``fr3_hand``, ``fr3_flange``); a user file has the same form. The safety filter only ever needs,
for a body part at ``p``, the *witness point* ``w`` of each primitive (the point of the
primitive's core closest to ``p``: the centre, the closest point of the segment, the box point
closest to ``p``), the surface distance ``||p - w|| - r`` and the velocity of the material point
at ``w``. With ``c`` a point of the link and Pinocchio's world-frame Jacobian of that link
``[J_v; J_w]``, a material point ``w`` moves with::

    wdot = J(w) qdot,   J(w) = J_c - [w - c]_x J_w        (rigid body; J_c = J at c)

so ``GeometryState`` carries, per primitive, its reference point ``c`` (the sphere or box centre,
or the capsule's end ``a``), ``J_c`` and the link's angular Jacobian ``J_w``. Because the
distance from ``p`` to the core is minimised over the core, its derivative along the motion is
the derivative at the fixed material witness point (envelope theorem): ``n . (J(w) qdot - pdot)``
with ``n = (w - p) / ||w - p||`` is the exact rate of the distance, not an approximation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from shared.robot import dh

#: Shipped presets (one YAML file, one mapping per preset).
PRESETS_FILE = Path(__file__).with_name("collision_models.yaml")
#: Geometry of the services, ``hcbf up`` and new scenarios (wave 2 decision).
DEFAULT_GEOMETRY = "fr3_hand"
#: Geometry of the paper's experiments (Table 3, Table 1, Fig. 10): one sphere per link midpoint.
PAPER_GEOMETRY = "paper"
#: Link names a primitive may name (``tool`` = the flange frame).
LINKS: tuple[str, ...] = (*dh.LINK_NAMES, dh.HAND_FRAME, "tool")
TOOL_FRAME = dh.FLANGE_FRAME
KINDS: tuple[str, ...] = ("sphere", "capsule", "box")
SPHERE, CAPSULE, BOX = 0, 1, 2
#: A capsule shorter than this is degenerate (write a sphere instead).
MIN_CAPSULE_LENGTH = 1e-4


class GeometryError(ValueError):
    """A collision model is malformed; names the file, the entry and the reason."""

    def __init__(self, source: str, entry: str, reason: str) -> None:
        super().__init__(f"collision model {source}: {entry}: {reason}")
        self.source, self.entry, self.reason = source, entry, reason


@dataclass(frozen=True)
class Primitive:
    """One primitive in the frame of ``link``. Unused fields are ``None``."""

    type: str
    link: str
    name: str
    radius: float = 0.0
    center: tuple[float, float, float] | None = None  # sphere, box
    a: tuple[float, float, float] | None = None  # capsule
    b: tuple[float, float, float] | None = None  # capsule
    half_extents: tuple[float, float, float] | None = None  # box
    axes: tuple[tuple[float, float, float], ...] | None = None  # box: 3 rows

    @property
    def frame(self) -> str:
        """The URDF frame the coordinates are expressed in."""
        return TOOL_FRAME if self.link == "tool" else self.link


@dataclass
class CollisionModel:
    """A named list of primitives (a preset, a user file, plus optional tool primitives)."""

    name: str
    primitives: list[Primitive]
    source: str = "<code>"
    description: str = ""
    margin: float = 0.0  # documented extra radius already included in the primitives

    def __len__(self) -> int:
        return len(self.primitives)

    @property
    def sphere_only(self) -> bool:
        return all(p.type == "sphere" for p in self.primitives)

    def with_tool(self, entries: list[dict] | None, source: str = "tool") -> "CollisionModel":
        """This model plus user tool primitives (``link`` defaults to ``tool``)."""
        if not entries:
            return self
        extra = parse_primitives(
            [{"link": "tool", **e} if isinstance(e, dict) else e for e in entries], source, "tool"
        )
        return CollisionModel(self.name + "+tool", [*self.primitives, *extra], self.source, self.description, self.margin)


# ---------------------------------------------------------------------------- parsing


def _vec(value: Any, source: str, entry: str, key: str, n: int = 3) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise GeometryError(source, entry, f"{key} must be a list of {n} numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise GeometryError(source, entry, f"{key} must hold finite numbers, got {value!r}")
        out.append(float(v))
    return tuple(out)


def _radius(value: Any, source: str, entry: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise GeometryError(source, entry, f"radius must be a finite number >= 0, got {value!r}")
    return float(value)


_FIELDS = {
    "sphere": {"type", "link", "name", "center", "radius"},
    "capsule": {"type", "link", "name", "a", "b", "radius"},
    "box": {"type", "link", "name", "center", "half_extents", "axes"},
}


def parse_primitive(raw: Any, source: str, entry: str) -> Primitive:
    """Validate one primitive mapping (see the module docstring for the fields)."""
    if not isinstance(raw, dict):
        raise GeometryError(source, entry, f"must be a mapping, got {raw!r}")
    kind = raw.get("type")
    if kind not in KINDS:
        raise GeometryError(source, entry, f"type must be one of {', '.join(KINDS)}, got {kind!r}")
    unknown = sorted(set(raw) - _FIELDS[kind])
    if unknown:
        raise GeometryError(source, entry, f"unknown field(s) {unknown} for a {kind}; allowed: {sorted(_FIELDS[kind])}")
    link = raw.get("link")
    if link not in LINKS:
        raise GeometryError(source, entry, f"unknown link {link!r}; links are {', '.join(LINKS)}")
    name = str(raw.get("name", entry))
    if kind == "sphere":
        for key in ("center", "radius"):
            if key not in raw:
                raise GeometryError(source, entry, f"a sphere needs {key!r}")
        return Primitive("sphere", link, name, _radius(raw["radius"], source, entry),
                         center=_vec(raw["center"], source, entry, "center"))
    if kind == "capsule":
        for key in ("a", "b", "radius"):
            if key not in raw:
                raise GeometryError(source, entry, f"a capsule needs {key!r}")
        a, b = _vec(raw["a"], source, entry, "a"), _vec(raw["b"], source, entry, "b")
        if math.dist(a, b) < MIN_CAPSULE_LENGTH:
            raise GeometryError(source, entry, f"degenerate capsule: |b - a| < {MIN_CAPSULE_LENGTH} m (use a sphere)")
        return Primitive("capsule", link, name, _radius(raw["radius"], source, entry), a=a, b=b)
    for key in ("center", "half_extents", "axes"):
        if key not in raw:
            raise GeometryError(source, entry, f"a box needs {key!r}")
    half = _vec(raw["half_extents"], source, entry, "half_extents")
    if min(half) <= 0:
        raise GeometryError(source, entry, f"half_extents must be > 0, got {list(half)}")
    axes_raw = raw["axes"]
    if not isinstance(axes_raw, (list, tuple)) or len(axes_raw) != 3:
        raise GeometryError(source, entry, "axes must be 3 rows of 3 numbers (unit, orthogonal)")
    axes = np.array([_vec(r, source, entry, "axes row") for r in axes_raw])
    if not np.allclose(axes @ axes.T, np.eye(3), atol=1e-6):
        raise GeometryError(source, entry, "axes must be 3 orthogonal unit vectors")
    return Primitive("box", link, name, 0.0, center=_vec(raw["center"], source, entry, "center"),
                     half_extents=half, axes=tuple(tuple(float(v) for v in r) for r in axes))


def parse_primitives(entries: Any, source: str, where: str = "primitives") -> list[Primitive]:
    if not isinstance(entries, list) or not entries:
        raise GeometryError(source, where, "must be a non-empty list of primitives")
    out = [parse_primitive(e, source, f"{where}[{i}]") for i, e in enumerate(entries)]
    names = [p.name for p in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise GeometryError(source, where, f"primitive names must be unique, repeated: {dup}")
    return out


def _load_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise GeometryError(str(path), "<file>", f"not valid YAML: {exc}") from None
    except OSError as exc:
        raise GeometryError(str(path), "<file>", f"cannot read: {exc}") from None


def _model_from_mapping(name: str, raw: Any, source: str) -> CollisionModel:
    if not isinstance(raw, dict):
        raise GeometryError(source, name, "a model must be a mapping with 'primitives'")
    unknown = sorted(set(raw) - {"description", "margin", "primitives", "reference"})
    if unknown:
        raise GeometryError(source, name, f"unknown field(s) {unknown}")
    margin = raw.get("margin", 0.0)
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not margin >= 0:
        raise GeometryError(source, f"{name}.margin", f"must be a number >= 0, got {margin!r}")
    prims = parse_primitives(raw.get("primitives"), source, f"{name}.primitives")
    return CollisionModel(name, prims, source, str(raw.get("description", "")), float(margin))


def preset_names() -> list[str]:
    raw = _load_yaml(PRESETS_FILE)
    return [k for k in raw["presets"]]


def load_collision_model(spec: str | Path = DEFAULT_GEOMETRY, tool: list[dict] | None = None) -> CollisionModel:
    """A preset name (``paper``, ``fr3_hand``, ``fr3_flange``) or a YAML file with ``primitives``.

    ``tool`` adds primitives in the tool (flange) frame, e.g. a box around a gripped part.
    """
    text = str(spec)
    raw = _load_yaml(PRESETS_FILE)
    presets = raw.get("presets", {})
    if text in presets:
        model = _model_from_mapping(text, presets[text], str(PRESETS_FILE))
    else:
        path = Path(text)
        if not path.suffix or not path.is_file():
            raise GeometryError(
                text, "geometry", f"no such preset or file; presets are {', '.join(presets)}, or give a .yaml path"
            )
        model = _model_from_mapping(path.stem, _load_yaml(path), str(path))
    return model.with_tool(tool)


def reference_capsules() -> list[Primitive]:
    """Franka's coarse collision capsules of the FR3 + Franka Hand (franka_description), unmargined.

    These are what the barrier geometry must enclose (``hcbf robot coverage``). They are stored
    in their published form (centre, axis, radius, length, optional yaw of the link frame) in the
    ``reference`` section of the presets file and converted here, independently of the presets.
    """
    raw = _load_yaml(PRESETS_FILE)["reference"]
    out = []
    for i, r in enumerate(raw):
        yaw = float(r.get("yaw", 0.0))
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        axis = np.zeros(3)
        axis["xyz".index(r["axis"])] = 1.0
        centre = np.asarray(r["center"], dtype=float)
        half = 0.5 * float(r["length"]) * axis
        a, b = rot @ (centre - half), rot @ (centre + half)
        out.append(Primitive("capsule", r["link"], f"ref_{r['link']}_{i}", float(r["radius"]),
                             a=tuple(a.tolist()), b=tuple(b.tolist())))
    return out


# ---------------------------------------------------------------------------- state at q

_EYES: dict[int, np.ndarray] = {}


@dataclass
class GeometryState:
    """The primitives in the base frame at one configuration, with the Jacobians of the rows.

    Per primitive ``j``: ``kind`` (SPHERE / CAPSULE / BOX), ``a`` (reference point: sphere or box
    centre, capsule end a), ``b`` (capsule end b; ``a`` otherwise), ``radius`` (0 for boxes),
    ``axes`` (box axes as rows, identity otherwise), ``half`` (box half extents), ``Jc`` the
    positional Jacobian of the material point at ``a`` (3, n), ``Jw`` the link's angular Jacobian.
    ``fixed`` marks primitives no joint moves (``Jc`` and ``Jw`` zero).
    """

    kind: np.ndarray  # (m,) int
    a: np.ndarray  # (m, 3)
    b: np.ndarray  # (m, 3)
    radius: np.ndarray  # (m,)
    Jc: np.ndarray  # (m, 3, n)
    Jw: np.ndarray  # (m, 3, n)
    axes: np.ndarray = field(default=None)  # type: ignore[assignment]  # (m, 3, 3)
    half: np.ndarray = field(default=None)  # type: ignore[assignment]  # (m, 3)
    names: list[str] = field(default_factory=list)
    links: list[str] = field(default_factory=list)
    #: Derived from ``kind`` unless given (the robot model passes its constant flags: this
    #: object is built every control cycle).
    sphere_only: bool | None = None
    has_box: bool | None = None

    def __post_init__(self) -> None:
        m = self.a.shape[0]
        if self.axes is None:
            self.axes = _EYES.get(m)
            if self.axes is None:
                self.axes = _EYES[m] = np.broadcast_to(np.eye(3), (m, 3, 3))  # read-only, shared
        if self.half is None:
            self.half = np.zeros((m, 3))
        if self.sphere_only is None:
            self.sphere_only = bool((self.kind == SPHERE).all())
        if self.has_box is None:
            self.has_box = bool((self.kind == BOX).any())

    def __len__(self) -> int:
        return self.a.shape[0]

    @classmethod
    def spheres(cls, positions: np.ndarray, jacobians: np.ndarray, radii: np.ndarray,
                names: list[str] | None = None) -> "GeometryState":
        """Sphere-only geometry from centres, their Jacobians and radii (the paper's model)."""
        P = np.asarray(positions, dtype=float).reshape(-1, 3)
        J = np.asarray(jacobians, dtype=float)
        m = P.shape[0]
        n = J.shape[2] if J.ndim == 3 else 0
        return cls(np.zeros(m, dtype=int), P, P, np.asarray(radii, dtype=float).reshape(m),
                   J.reshape(m, 3, n), np.zeros((m, 3, n)), names=list(names or [f"sphere{j}" for j in range(m)]))

    @property
    def fixed(self) -> np.ndarray:
        return ~(np.abs(self.Jc).reshape(len(self), -1).any(axis=1) | np.abs(self.Jw).reshape(len(self), -1).any(axis=1))

    def witness(self, points: np.ndarray) -> np.ndarray:
        """Witness points (k, m, 3): per point and primitive, the closest point of its core."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        a = self.a[None, :, :]
        if self.sphere_only:
            return np.broadcast_to(a, (P.shape[0], *self.a.shape))
        seg = self.b - self.a  # (m, 3)
        len2 = (seg * seg).sum(axis=1)
        rel = P[:, None, :] - a  # (k, m, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(len2 > 0, (rel * seg).sum(axis=2) / np.where(len2 > 0, len2, 1.0), 0.0)
        w = a + np.clip(s, 0.0, 1.0)[..., None] * seg[None]
        if self.has_box:
            box = self.kind == BOX
            local = np.einsum("mij,kmj->kmi", self.axes[box], rel[:, box])  # box coordinates
            clamped = np.clip(local, -self.half[box], self.half[box])
            inside = (np.abs(local) <= self.half[box]).all(axis=2)
            # A point inside the box: its witness is the closest face point (signed distance).
            gap = self.half[box] - np.abs(local)
            face = gap.argmin(axis=2)
            onface = clamped.copy()
            sel = np.take_along_axis(local, face[..., None], 2)[..., 0]
            hsel = np.take_along_axis(np.broadcast_to(self.half[box], local.shape), face[..., None], 2)[..., 0]
            np.put_along_axis(onface, face[..., None], (np.sign(sel) + (sel == 0)) [..., None] * hsel[..., None], 2)
            clamped = np.where(inside[..., None], onface, clamped)
            w[:, box] = self.a[box][None] + np.einsum("mji,kmj->kmi", self.axes[box], clamped)
        return w

    def inside_box(self, points: np.ndarray) -> np.ndarray:
        """(k, m) bool: the point lies inside a box primitive (its distance is then negative)."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.zeros((P.shape[0], len(self)), dtype=bool)
        if self.has_box:
            box = self.kind == BOX
            local = np.einsum("mij,kmj->kmi", self.axes[box], P[:, None, :] - self.a[box][None])
            out[:, box] = (np.abs(local) < self.half[box]).all(axis=2)
        return out

    def surface_distance(self, points: np.ndarray, radii: np.ndarray | float = 0.0) -> np.ndarray:
        """(k, m) signed distance between the primitives and spheres at ``points`` (m)."""
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        w = self.witness(P)
        d = np.sqrt(((w - P[:, None, :]) ** 2).sum(axis=2))
        d = np.where(self.inside_box(P), -d, d)
        return d - self.radius[None, :] - np.broadcast_to(np.asarray(radii, dtype=float), (P.shape[0],))[:, None]

    def to_json(self) -> list[dict[str, Any]]:
        """The primitives in the base frame, in the ``hcbf robot geometry`` form."""
        out: list[dict[str, Any]] = []
        for j in range(len(self)):
            link = self.links[j] if j < len(self.links) else ""
            if self.kind[j] == SPHERE:
                out.append({"type": "sphere", "link": link, "center": self.a[j].tolist(), "radius": float(self.radius[j])})
            elif self.kind[j] == CAPSULE:
                out.append({"type": "capsule", "link": link, "a": self.a[j].tolist(), "b": self.b[j].tolist(),
                            "radius": float(self.radius[j])})
            else:
                out.append({"type": "box", "link": link, "center": self.a[j].tolist(),
                            "half_extents": self.half[j].tolist(), "axes": self.axes[j].tolist()})
            if j < len(self.names):
                out[-1]["name"] = self.names[j]
        return out
