"""Time-varying distance barriers between robot spheres and body-part spheres (Eq. 11-13).

For a robot sphere ``j`` (centre ``p_j(q)``, radius ``R_j``) and an obstacle sphere ``i``
(a body part: centre ``p_i(t)``, velocity ``pdot_i``, radius ``R_i``)::

    h_ij      = ||p_j - p_i|| - (R_j + R_i) - eps                          (Eq. 11)
    dh_ij/dt  = A_ij (J_j qdot - pdot_i),  A_ij = (p_j - p_i)^T / ||p_j - p_i||   (Eq. 13)

and the CBF condition ``dh/dt >= -gamma h`` (Eq. 10 with alpha(h) = gamma h) becomes one linear
row in ``qdot``::

    (A_ij J_j) qdot >= -gamma h_ij + A_ij pdot_i

``barrier_rows`` builds all rows at once, obstacle-major (the ``m`` rows of obstacle 0 first),
vectorised with NumPy because this runs every control cycle.

``geometry_rows`` is the same for any barrier geometry (``shared.robot.geometry``: spheres,
capsules, boxes). For a primitive ``j`` the robot point is the *witness* ``w_ij``, the point of
the primitive's core closest to the body part, and ``R_j`` its radius::

    h_ij = ||w_ij - p_i|| - (R_j + R_i) - eps          (exact surface distance minus eps)
    row  = A_ij J(w_ij),   J(w) = J_c - [w - c]_x J_w   (the material point at w)

which is Eq. 11-13 with ``p_j`` replaced by ``w_ij`` (for a sphere ``w_ij = p_j``). A row whose
Jacobian is zero (a primitive on the fixed base, or on the joint-1 axis) cannot be changed by any
joint velocity: it is kept for ``h`` and reported, but never constrains the QP (``actuated``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from collections.abc import Sequence

import numpy as np

from services.safety import kernels
from shared.robot.geometry import GeometryState
from shared.robot.kernels import owned
from shared.wire import MAX_PRIORITY, BodyParts

#: Largest priority level accepted (0 is the highest priority, e.g. the head): the wire's, so
#: every decoded body part has a level the filter handles.
MAX_LEVEL = MAX_PRIORITY
#: Centres closer than this have no defined normal; the row then pushes along +z.
_MIN_DISTANCE = 1e-9


class FilterInputError(ValueError):
    """An input of the safety filter is malformed; ``field`` names it."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def _finite_array(name: str, value, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a checked float64 array of ``shape`` (``None``: any length), writable and
    C-contiguous (``shared.robot.kernels.owned``); :class:`FilterInputError` naming ``name``
    otherwise."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = owned(value)  # the hot path: no conversion
    else:
        try:
            arr = np.asarray(value)
            if arr.dtype.kind == "c":
                raise FilterInputError(name, "must be real, got complex values")
            arr = arr.astype(float)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, FilterInputError):
                raise
            raise FilterInputError(name, f"not numeric ({exc})") from None
    got = arr.shape
    if got != shape and (len(got) != len(shape) or any(s is not None and s != a for s, a in zip(shape, got))):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise FilterInputError(name, f"expected shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise FilterInputError(f"{name}[{', '.join(map(str, bad.tolist()))}]", "is not finite")
    return arr


def _radii(value, k: int) -> np.ndarray:
    radii = _finite_array("obstacles.radii", value, (k,))
    if np.any(radii < 0):
        raise FilterInputError(f"obstacles.radii[{int(np.argmin(radii))}]", "must be >= 0")
    return radii


@dataclass
class SphereObstacles:
    """Obstacle spheres (body parts) with velocity and an integer priority level (0 highest).

    Built from raw arrays (tests, the simulator, benchmarks: anything in-process), every field
    is checked and a bad one raises :class:`FilterInputError`. Built from a decoded
    :class:`~shared.wire.BodyParts` (:meth:`from_body_parts`), the codec's checks stand.
    """

    positions: np.ndarray  # (k, 3) m, robot base frame
    velocities: np.ndarray  # (k, 3) m/s
    radii: np.ndarray  # (k,) m
    priorities: np.ndarray  # (k,) int
    names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.positions = _finite_array("obstacles.positions", self.positions, (None, 3))
        k = self.positions.shape[0]
        self.velocities = _finite_array("obstacles.velocities", self.velocities, (k, 3))
        self.radii = _radii(self.radii, k)
        prio = _finite_array("obstacles.priorities", self.priorities, (k,))
        if np.any(prio != np.round(prio)) or np.any(prio < 0) or np.any(prio > MAX_LEVEL):
            raise FilterInputError("obstacles.priorities", f"must be integers in [0, {MAX_LEVEL}]")
        self.priorities = prio.astype(int)
        if not self.names:
            self.names = [f"obstacle{i}" for i in range(k)]
        elif len(self.names) != k:
            raise FilterInputError("obstacles.names", f"expected {k} names, got {len(self.names)}")

    def __len__(self) -> int:
        return self.positions.shape[0]

    @classmethod
    def empty(cls) -> "SphereObstacles":
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=int), [])

    @classmethod
    def from_body_parts(
        cls, msg: BodyParts, positions: np.ndarray | None = None, radii: np.ndarray | None = None,
        checked: bool = False,
    ) -> "SphereObstacles":
        """The spheres of a decoded (so valid) message, without checking them again.

        The codec guarantees what ``__init__`` would check: float64 ``(k, 3)`` and ``(k,)``
        arrays, all finite, radii >= 0, int64 priorities in 0..MAX_LEVEL, ``k`` names. Only
        ``positions`` and ``radii`` given in place of the message's (derived from it, e.g. by the
        separation margin) are checked here, unless ``checked``: they come from
        ``separation.separate_checked``'s kernel, which made them float64 of those shapes and
        returned that they are finite with radii >= 0. The arrays are shared with ``msg``, not
        copied.
        """
        k = msg.k
        obstacles = object.__new__(cls)
        if checked and positions is not None and radii is not None:
            obstacles.positions, obstacles.radii = positions, radii
        else:
            obstacles.positions = (
                msg.positions if positions is None else _finite_array("obstacles.positions", positions, (k, 3))
            )
            obstacles.radii = msg.radii if radii is None else _radii(radii, k)
        obstacles.velocities = msg.velocities
        obstacles.priorities = msg.priorities
        obstacles.names = list(msg.names)
        return obstacles

    @classmethod
    def from_parts(cls, parts: Sequence[dict]) -> "SphereObstacles":
        """From dicts with ``position``, ``velocity`` (optional), ``radius``, ``priority``, ``name``."""
        if not parts:
            return cls.empty()
        return cls(
            np.array([p["position"] for p in parts], dtype=float),
            np.array([p.get("velocity", (0.0, 0.0, 0.0)) for p in parts], dtype=float),
            np.array([p["radius"] for p in parts], dtype=float),
            np.array([p.get("priority", 0) for p in parts]),
            [str(p.get("name", f"obstacle{i}")) for i, p in enumerate(parts)],
        )


@dataclass
class BarrierRows:
    """All CBF rows of one cycle: ``C qdot >= lower`` plus per-pair diagnostics."""

    C: np.ndarray  # (k*m, n)
    lower: np.ndarray  # (k*m,)
    h: np.ndarray  # (k, m) barrier value per (obstacle, robot sphere)
    distance: np.ndarray  # (k, m) centre distance
    normal: np.ndarray  # (k, m, 3) A_ij
    obstacle_of_row: np.ndarray  # (k*m,) obstacle index of each row
    #: (rows,) False where the row's Jacobian is zero: no joint velocity can change it.
    actuated: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.actuated is None:
            self.actuated = np.ones(self.lower.shape[0], dtype=bool)


#: A row whose Jacobian has a smaller 1-norm than this (m/rad) is unactuated.
UNACTUATED_NORM = 1e-9


_OBSTACLE_OF_ROW: dict[tuple[int, int], np.ndarray] = {}


def _obstacle_of_row(k: int, m: int) -> np.ndarray:
    """``np.repeat(np.arange(k), m)``, cached read-only (every cycle of a layout needs it)."""
    out = _OBSTACLE_OF_ROW.get((k, m))
    if out is None:
        if len(_OBSTACLE_OF_ROW) > 256:
            _OBSTACLE_OF_ROW.clear()
        out = _OBSTACLE_OF_ROW[(k, m)] = np.repeat(np.arange(k), m)
        out.flags.writeable = False
    return out


def geometry_rows(
    geometry: GeometryState,
    obstacles: SphereObstacles,
    gamma: np.ndarray,
    epsilon: float = 0.0,
    reference: bool = False,
) -> BarrierRows:
    """Eq. 11-13 for every (obstacle i, primitive j) of any barrier geometry (see module doc).

    Runs the compiled kernel (``services.safety.kernels``) when enabled, the NumPy code below
    otherwise (``reference=True`` forces it: the tests compare both)."""
    if kernels.ENABLED and not reference:
        k = len(obstacles)
        C, lower, h, dist, normal, actuated = kernels.rows(
            geometry.kind, geometry.a, geometry.b, geometry.radius, geometry.Jc, geometry.Jw, geometry.axes,
            geometry.half, obstacles.positions, obstacles.velocities, obstacles.radii,
            np.ascontiguousarray(gamma, dtype=float), float(epsilon), bool(geometry.sphere_only),
        )
        return BarrierRows(C, lower, h, dist, normal, _obstacle_of_row(k, len(geometry)), actuated)
    P = obstacles.positions
    k, m, n = len(obstacles), len(geometry), geometry.Jc.shape[2]
    W = geometry.witness(P)  # (k, m, 3)
    diff = W - P[:, None, :]
    dist = np.sqrt((diff * diff).sum(axis=2))
    if dist.min(initial=np.inf) > _MIN_DISTANCE:
        normal = diff / dist[..., None]
    else:
        safe = dist > _MIN_DISTANCE
        normal = np.where(safe[..., None], diff / np.where(safe, dist, 1.0)[..., None], (0.0, 0.0, 1.0))
    if geometry.has_box:
        inside = geometry.inside_box(P)
        if inside.any():  # signed distance: the part is inside a box, the witness is on a face
            dist = np.where(inside, -dist, dist)
            normal = np.where(inside[..., None], -normal, normal)
    h = dist - geometry.radius[None, :] - obstacles.radii[:, None] - epsilon
    C = (normal[:, :, None, :] @ geometry.Jc[None]).reshape(k * m, n)
    if not geometry.sphere_only:
        # + ((w - c) x A)^T J_w: the witness is not the reference point of the primitive.
        lever = np.cross(W - geometry.a[None], normal)  # (k, m, 3)
        C = C + (lever[:, :, None, :] @ geometry.Jw[None]).reshape(k * m, n)
    rhs = -gamma[:, None] * h + (normal * obstacles.velocities[:, None, :]).sum(axis=2)
    return BarrierRows(
        C=C,
        lower=rhs.reshape(k * m),
        h=h,
        distance=dist,
        normal=normal,
        obstacle_of_row=np.repeat(np.arange(k), m),
        actuated=np.abs(C).sum(axis=1) > UNACTUATED_NORM,
    )


def barrier_rows(
    sphere_positions: np.ndarray,
    sphere_jacobians: np.ndarray,
    sphere_radii: np.ndarray,
    obstacles: SphereObstacles,
    gamma: np.ndarray,
    epsilon: float = 0.0,
) -> BarrierRows:
    """Eq. 11-13 for every (obstacle i, robot sphere j); ``gamma`` is per obstacle, shape (k,).

    The paper's sphere-only form of :func:`geometry_rows` (its NumPy reference path)."""
    P = np.asarray(sphere_positions, dtype=float).reshape(-1, 3)
    geometry = GeometryState.spheres(P, np.asarray(sphere_jacobians, dtype=float), sphere_radii)
    return geometry_rows(geometry, obstacles, gamma, epsilon, reference=True)
