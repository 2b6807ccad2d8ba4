"""Static workspace obstacles (table, walls, fixtures): the environment class above level 0.

A cell config lists them (``safety.environment`` of the service, ``environment`` of a scenario)::

    - {type: plane, name: table, normal: [0, 0, 1], point: [0, 0, 0]}    # free side: n.(x - point) >= 0
    - {type: box, name: fixture, center: [0.6, 0.4, 0.1], half_extents: [0.1, 0.1, 0.1]}
      # optional axes: [[..], [..], [..]] (rows, unit, orthogonal; default the base axes)

Their barrier rows are never relaxed in any stage of the filter (wave 2: never traded for a body
part, nor a body part for them); a cycle that is infeasible with them stops. For a robot primitive
``j`` (reference point ``c``, Jacobians ``J_c``, ``J_w``, radius ``R``):

* plane (unit normal ``n``, offset ``d = n . point``): the distance of a sphere, capsule or box to
  a plane is attained at a vertex of its core, so each core vertex ``x`` (sphere centre, both
  capsule ends, the 8 box corners) gives one row
  ``h = n . x - d - R - eps``, ``(n^T J(x)) qdot >= -gamma h``;
* box (centre, half extents, axes): the witness ``w`` on the primitive's core (a segment) minimises
  the distance to the box, a convex function of the segment parameter, found by golden-section
  search; ``h = ||w - q|| - R - eps`` with ``q`` the box point closest to ``w`` (negative inside).
  A robot *box* is replaced by the capsule that encloses it (conservative).

``J(x) = J_c - [x - c]_x J_w`` as in ``shared.robot.geometry``. Obstacles are static, so there is
no velocity term.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.safety import kernels
from shared.config_errors import check_keys
from shared.robot.geometry import BOX, CAPSULE, GeometryState
from shared.robot.kernels import owned

#: Golden-section iterations for segment-vs-box witnesses: 0.618^40 * |segment| < 1e-8 m.
GOLDEN_ITERATIONS = 40
INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Plane:
    name: str
    normal: np.ndarray  # (3,) unit, pointing to the free side
    offset: float  # n . point


@dataclass(frozen=True)
class Box:
    name: str
    center: np.ndarray  # (3,)
    half_extents: np.ndarray  # (3,) > 0
    axes: np.ndarray  # (3, 3) rows


@dataclass
class EnvironmentRows:
    """Rows ``C qdot >= lower`` of the static obstacles plus per-obstacle smallest ``h``."""

    C: np.ndarray  # (r, n)
    lower: np.ndarray  # (r,)
    h: np.ndarray  # (r,)
    obstacle_of_row: np.ndarray  # (r,) index into Environment.names
    actuated: np.ndarray  # (r,) bool

    def min_h(self, names: list[str]) -> dict[str, float]:
        out: dict[str, float] = {}
        for i, name in enumerate(names):
            sel = self.obstacle_of_row == i
            out[name] = float(self.h[sel].min()) if sel.any() else math.inf
        return out


def _vec(raw: dict, key: str, where: str) -> np.ndarray:
    v = raw.get(key)
    if not isinstance(v, (list, tuple)) or len(v) != 3 or not all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v
    ):
        raise ValueError(f"{where}.{key}: must be 3 finite numbers, got {v!r}")
    return np.asarray(v, dtype=float)


@dataclass
class Environment:
    """The static obstacles of one cell."""

    planes: list[Plane] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.planes] + [b.name for b in self.boxes]

    def __len__(self) -> int:
        return len(self.planes) + len(self.boxes)

    @classmethod
    def from_config(cls, entries: Any, where: str = "environment") -> "Environment":
        """Validate config entries (see the module docstring); errors name the entry."""
        if entries in (None, []):
            return cls()
        if not isinstance(entries, list):
            raise ValueError(f"{where}: must be a list of obstacles, got {entries!r}")
        planes, boxes = [], []
        for i, raw in enumerate(entries):
            w = f"{where}[{i}]"
            if not isinstance(raw, dict):
                raise ValueError(f"{w}: must be a mapping")
            kind = raw.get("type")
            name = str(raw.get("name", f"{kind}{i}"))
            if kind == "plane":
                check_keys(raw, ("type", "name", "normal", "point"), w, source="for a plane")
                n = _vec(raw, "normal", w)
                norm = float(np.linalg.norm(n))
                if norm < 1e-9:
                    raise ValueError(f"{w}.normal: must not be zero")
                n = n / norm
                point = _vec(raw, "point", w) if "point" in raw else np.zeros(3)
                planes.append(Plane(name, n, float(n @ point)))
            elif kind == "box":
                check_keys(raw, ("type", "name", "center", "half_extents", "axes"), w, source="for a box")
                half = _vec(raw, "half_extents", w)
                if half.min() <= 0:
                    raise ValueError(f"{w}.half_extents: must be > 0, got {half.tolist()}")
                axes = np.asarray(raw.get("axes", np.eye(3).tolist()), dtype=float)
                if axes.shape != (3, 3) or not np.allclose(axes @ axes.T, np.eye(3), atol=1e-6):
                    raise ValueError(f"{w}.axes: must be 3 orthogonal unit row vectors")
                boxes.append(Box(name, _vec(raw, "center", w), half, axes))
            else:
                raise ValueError(f"{w}.type: must be 'plane' or 'box', got {kind!r}")
        names = [p.name for p in planes] + [b.name for b in boxes]
        if len(set(names)) != len(names):
            raise ValueError(f"{where}: obstacle names must be unique, got {names}")
        return cls(planes, boxes)

    # -- rows ------------------------------------------------------------------------------
    def rows(self, geometry: GeometryState, gamma: float, epsilon: float = 0.0,
             reference: bool = False) -> EnvironmentRows:
        """The rows of every obstacle, planes first, each obstacle's rows together. They come
        from compiled passes (``services.safety.kernels.environment_planes`` and
        ``environment_boxes``) when the kernels are on, from the NumPy code below otherwise
        (``reference=True`` forces it: the tests compare both)."""
        n = geometry.Jc.shape[2]
        Cs, lows, hs, owners = [], [], [], []
        actuated = []
        if self.planes and kernels.ENABLED and not reference:
            normals, offsets = self._plane_arrays()
            # owned: a sphere-only model's axes are a read-only broadcast (one compiled signature).
            C, low, h, owner, act = kernels.environment_planes(
                geometry.kind, geometry.a, geometry.b, geometry.radius, geometry.Jc, geometry.Jw,
                owned(geometry.axes), geometry.half, normals, offsets, float(gamma), float(epsilon))
            Cs.append(C), lows.append(low), hs.append(h), owners.append(owner), actuated.append(act)
        elif self.planes:
            X, src, r = _core_vertices(geometry)
            for i, plane in enumerate(self.planes):
                h = X @ plane.normal - plane.offset - r - epsilon
                C = _rows_at(geometry, src, X, np.broadcast_to(plane.normal, X.shape))
                Cs.append(C), lows.append(-gamma * h), hs.append(h), owners.append(np.full(len(h), i))
                actuated.append(np.abs(C).sum(axis=1) > 1e-9)
        if self.boxes and kernels.ENABLED and not reference:
            centers, halves, box_axes = self._box_arrays()
            C, low, h, owner, act = kernels.environment_boxes(
                geometry.kind, geometry.a, geometry.b, geometry.radius, geometry.Jc, geometry.Jw,
                owned(geometry.axes), geometry.half, centers, halves, box_axes, float(gamma),
                float(epsilon), len(self.planes), GOLDEN_ITERATIONS, INV_PHI)
            Cs.append(C), lows.append(low), hs.append(h), owners.append(owner), actuated.append(act)
        elif self.boxes:
            a, b, r = _core_segments(geometry)
            for i, box in enumerate(self.boxes):
                w, q, d = _segment_box(a, b, box)
                h = d - r - epsilon
                diff = w - q
                norm = np.linalg.norm(diff, axis=1)
                normal = np.where(norm[:, None] > 1e-12, diff / np.maximum(norm, 1e-12)[:, None], _face_normal(w, box))
                normal = np.where((d < 0)[:, None], -normal, normal)
                C = _rows_at(geometry, np.arange(len(geometry)), w, normal)
                Cs.append(C), lows.append(-gamma * h), hs.append(h)
                owners.append(np.full(len(h), len(self.planes) + i))
                actuated.append(np.abs(C).sum(axis=1) > 1e-9)
        if not Cs:
            z = np.zeros(0)
            return EnvironmentRows(np.zeros((0, n)), z, z, np.zeros(0, dtype=int), np.zeros(0, dtype=bool))
        if len(Cs) == 1:  # one block (one kernel's arrays, or one obstacle's): this call's own, no copy
            return EnvironmentRows(Cs[0], lows[0], hs[0], owners[0], actuated[0])
        return EnvironmentRows(np.vstack(Cs), np.concatenate(lows), np.concatenate(hs), np.concatenate(owners),
                               np.concatenate(actuated))

    def _box_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The boxes' centres ``(B, 3)``, half extents ``(B, 3)`` and axes ``(B, 3, 3)`` (cached)."""
        return self._arrays("_boxes_cache", self.boxes, lambda boxes: (
            np.array([b.center for b in boxes], dtype=float).reshape(-1, 3),
            np.array([b.half_extents for b in boxes], dtype=float).reshape(-1, 3),
            np.array([b.axes for b in boxes], dtype=float).reshape(-1, 3, 3)))

    def _plane_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The planes' unit normals ``(P, 3)`` and offsets ``(P,)`` (cached)."""
        return self._arrays("_planes_cache", self.planes, lambda planes: (
            np.array([p.normal for p in planes], dtype=float).reshape(-1, 3),
            np.array([p.offset for p in planes], dtype=float)))

    def _arrays(self, slot: str, items: list, build) -> tuple[np.ndarray, ...]:
        """``build(items)``'s arrays, read-only, built again only when ``items`` changed. The
        obstacles are frozen and the cache holds them, so their identity tells whether the list
        changed (an edit in place included)."""
        cached = self.__dict__.get(slot)  # (the obstacles it was built from, its arrays)
        if cached is None or len(cached[0]) != len(items) or any(a is not b for a, b in zip(cached[0], items)):
            arrays = build(items)
            for arr in arrays:
                arr.setflags(write=False)
            cached = self.__dict__[slot] = (tuple(items), arrays)
        return cached[1]

def _rows_at(geometry: GeometryState, src: np.ndarray, X: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """``n^T J(x)`` for material points ``X`` of primitives ``src`` with normals ``normal``."""
    C = np.einsum("ra,ran->rn", normal, geometry.Jc[src])
    lever = np.cross(X - geometry.a[src], normal)
    return C + np.einsum("ra,ran->rn", lever, geometry.Jw[src])


def _core_vertices(geometry: GeometryState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices of each primitive's core: (points, primitive index, radius)."""
    pts, src, rad = [], [], []
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    for j in range(len(geometry)):
        if geometry.kind[j] == CAPSULE:
            pts += [geometry.a[j], geometry.b[j]]
            src += [j, j]
            rad += [geometry.radius[j]] * 2
        elif geometry.kind[j] == BOX:
            local = corners * geometry.half[j]
            pts += list(geometry.a[j] + local @ geometry.axes[j])
            src += [j] * 8
            rad += [0.0] * 8
        else:
            pts.append(geometry.a[j])
            src.append(j)
            rad.append(geometry.radius[j])
    return np.array(pts).reshape(-1, 3), np.array(src, dtype=int), np.array(rad, dtype=float)


def _core_segments(geometry: GeometryState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each primitive as a segment + radius; a box as the capsule that encloses it."""
    a, b, r = geometry.a.copy(), geometry.b.copy(), geometry.radius.copy()
    for j in np.flatnonzero(geometry.kind == BOX):
        half = geometry.half[j]
        k = int(np.argmax(half))
        rest = np.delete(half, k)
        axis = geometry.axes[j][k]
        a[j] = geometry.a[j] - half[k] * axis
        b[j] = geometry.a[j] + half[k] * axis
        r[j] = float(np.linalg.norm(rest))
    return a, b, r


def _box_closest(x: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray]:
    """Closest box point to each ``x`` (m, 3) and the signed distance (negative inside)."""
    local = (x - box.center) @ box.axes.T
    clamped = np.clip(local, -box.half_extents, box.half_extents)
    q = box.center + clamped @ box.axes
    d = np.linalg.norm(x - q, axis=1)
    inside = (np.abs(local) < box.half_extents).all(axis=1)
    if inside.any():
        gap = (box.half_extents - np.abs(local))[inside]
        d[inside] = -gap.min(axis=1)
        face = gap.argmin(axis=1)
        loc = local[inside].copy()
        rows = np.arange(len(face))
        loc[rows, face] = np.sign(loc[rows, face] + (loc[rows, face] == 0)) * box.half_extents[face]
        q[inside] = box.center + loc @ box.axes
    return q, d


def _segment_box(a: np.ndarray, b: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Golden-section search of the segment parameter minimising the signed distance to ``box``."""
    lo, hi = np.zeros(len(a)), np.ones(len(a))
    seg = b - a

    def f(s: np.ndarray) -> np.ndarray:
        return _box_closest(a + s[:, None] * seg, box)[1]

    x1, x2 = hi - INV_PHI * (hi - lo), lo + INV_PHI * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(GOLDEN_ITERATIONS):
        left = f1 < f2
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x2n = np.where(left, x1, lo + INV_PHI * (hi - lo))
        x1n = np.where(left, hi - INV_PHI * (hi - lo), x2)
        x1, x2 = x1n, x2n
        f1, f2 = f(x1), f(x2)
    s = 0.5 * (lo + hi)
    # The ends too: the search is exact up to its bracket, the ends may be the minimum.
    cand = np.stack([np.zeros_like(s), s, np.ones_like(s)], axis=1)
    vals = np.stack([f(c) for c in cand.T], axis=1)
    s = cand[np.arange(len(s)), vals.argmin(axis=1)]
    w = a + s[:, None] * seg
    q, d = _box_closest(w, box)
    return w, q, d


def _face_normal(w: np.ndarray, box: Box) -> np.ndarray:
    local = (w - box.center) @ box.axes.T
    gap = box.half_extents - np.abs(local)
    face = gap.argmin(axis=1)
    sgn = np.sign(local[np.arange(len(w)), face])
    sgn[sgn == 0] = 1.0
    return box.axes[face] * sgn[:, None]
