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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from collections.abc import Sequence

import numpy as np

#: Largest priority level accepted (0 is the highest priority, e.g. the head).
MAX_LEVEL = 15
#: Centres closer than this have no defined normal; the row then pushes along +z.
_MIN_DISTANCE = 1e-9


class FilterInputError(ValueError):
    """An input of the safety filter is malformed; ``field`` names it."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def _finite_array(name: str, value, shape: tuple[int | None, ...]) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value  # the hot path: no conversion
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
    if len(got) != len(shape) or any(s is not None and s != a for s, a in zip(shape, got)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise FilterInputError(name, f"expected shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise FilterInputError(f"{name}[{', '.join(map(str, bad.tolist()))}]", "is not finite")
    return arr


@dataclass
class SphereObstacles:
    """Obstacle spheres (body parts) with velocity and an integer priority level (0 highest)."""

    positions: np.ndarray  # (k, 3) m, robot base frame
    velocities: np.ndarray  # (k, 3) m/s
    radii: np.ndarray  # (k,) m
    priorities: np.ndarray  # (k,) int
    names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.positions = _finite_array("obstacles.positions", self.positions, (None, 3))
        k = self.positions.shape[0]
        self.velocities = _finite_array("obstacles.velocities", self.velocities, (k, 3))
        self.radii = _finite_array("obstacles.radii", self.radii, (k,))
        if np.any(self.radii < 0):
            raise FilterInputError(f"obstacles.radii[{int(np.argmin(self.radii))}]", "must be >= 0")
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


def barrier_rows(
    sphere_positions: np.ndarray,
    sphere_jacobians: np.ndarray,
    sphere_radii: np.ndarray,
    obstacles: SphereObstacles,
    gamma: np.ndarray,
    epsilon: float = 0.0,
) -> BarrierRows:
    """Eq. 11-13 for every (obstacle i, robot sphere j); ``gamma`` is per obstacle, shape (k,)."""
    P = sphere_positions  # (m, 3)
    m, n = P.shape[0], sphere_jacobians.shape[2]
    k = len(obstacles)
    diff = P[None, :, :] - obstacles.positions[:, None, :]  # (k, m, 3): p_j - p_i
    dist = np.sqrt((diff * diff).sum(axis=2))
    if dist.min(initial=np.inf) > _MIN_DISTANCE:
        normal = diff / dist[..., None]
    else:
        safe = dist > _MIN_DISTANCE
        normal = np.where(safe[..., None], diff / np.where(safe, dist, 1.0)[..., None], (0.0, 0.0, 1.0))
    h = dist - sphere_radii[None, :] - obstacles.radii[:, None] - epsilon
    # Row (i, j): (A_ij J_j) qdot >= -gamma_i h_ij + A_ij pdot_i
    C = (normal[:, :, None, :] @ sphere_jacobians[None]).reshape(k * m, n)
    rhs = -gamma[:, None] * h + (normal * obstacles.velocities[:, None, :]).sum(axis=2)
    return BarrierRows(
        C=C,
        lower=rhs.reshape(k * m),
        h=h,
        distance=dist,
        normal=normal,
        obstacle_of_row=np.repeat(np.arange(k), m),
    )
