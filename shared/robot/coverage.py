"""Does the barrier geometry enclose the real robot? (``hcbf robot coverage``)

The reference is Franka's coarse collision model of the FR3 and the Franka Hand
(``geometry.reference_capsules``). At random configurations, points are drawn uniformly on the
surface of every reference capsule (its cylinder and its two hemispherical caps, by area); a point
is *covered* when it lies inside some primitive of the barrier geometry (signed surface distance
<= 0). ``max_gap_m`` is the largest signed distance of a reference point to the barrier geometry
(<= 0: everything inside; the target for ``fr3_hand`` is <= 0 with no tolerance).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shared.robot.geometry import CollisionModel, Primitive, reference_capsules
from shared.robot.model import RobotModel


def capsule_surface_points(a: np.ndarray, b: np.ndarray, r: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points uniform by area on the capsule surface around segment a-b, radius r."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    u = axis / length
    # An orthonormal frame around the axis.
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    side, cap = 2 * np.pi * r * length, 4 * np.pi * r * r
    on_side = rng.random(count) < side / (side + cap)
    out = np.empty((count, 3))
    ns = int(on_side.sum())
    t = rng.random(ns) * length
    phi = rng.random(ns) * 2 * np.pi
    out[on_side] = a + t[:, None] * u + r * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    nc = count - ns
    d = rng.normal(size=(nc, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    along = d @ u
    centre = np.where((along >= 0)[:, None], b, a)  # the hemisphere on the outer side of each end
    out[~on_side] = centre + r * d
    return out


def coverage(geometry: CollisionModel, samples: int = 200, points_per_config: int = 2000, seed: int = 0) -> dict[str, Any]:
    """The ``hcbf robot coverage`` report for ``geometry`` (see the module docstring)."""
    rng = np.random.default_rng(seed)
    barrier = RobotModel(geometry=geometry)
    refs = reference_capsules()
    ref_model = RobotModel(geometry=CollisionModel("reference", refs))
    areas = np.array([2 * np.pi * p.radius * np.linalg.norm(np.subtract(p.b, p.a)) + 4 * np.pi * p.radius**2 for p in refs])
    per_ref = np.maximum(1, np.round(points_per_config * areas / areas.sum()).astype(int))
    by_link: dict[str, dict[str, float]] = {}
    total = uncovered = 0
    worst = -np.inf
    for _ in range(samples):
        q = barrier.random_configuration(rng)
        g = barrier.compute(q).geometry
        r = ref_model.compute(q).geometry
        for j, prim in enumerate(refs):
            pts = capsule_surface_points(r.a[j], r.b[j], prim.radius, int(per_ref[j]), rng)
            gap = g.surface_distance(pts).min(axis=1) if len(g) else np.full(len(pts), np.inf)
            entry = by_link.setdefault(prim.link, {"points": 0, "uncovered": 0, "max_gap_m": -np.inf})
            bad = int((gap > 0).sum())
            entry["points"] += len(pts)
            entry["uncovered"] += bad
            entry["max_gap_m"] = max(entry["max_gap_m"], float(gap.max()))
            total += len(pts)
            uncovered += bad
            worst = max(worst, float(gap.max()))
    return {
        "preset": geometry.name,
        "samples": samples,
        "points_per_config": int(per_ref.sum()),
        "seed": seed,
        "points": total,
        "uncovered_fraction": uncovered / total if total else 0.0,
        "max_gap_m": worst,
        "by_link": {
            link: {"uncovered_fraction": e["uncovered"] / e["points"], "max_gap_m": e["max_gap_m"]}
            for link, e in by_link.items()
        },
    }
