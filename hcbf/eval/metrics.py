"""Metric definitions of the paper's tables and figures, as small pure functions.

* ``rmse``: tracking RMSE of Table 3, ``sqrt(mean_t ||p_ee(t) - p_d(t)||^2)`` (m) - the same
  definition as ``hcbf.sim.run_simulation`` (a test checks they agree on a run).
* ``d_min``: the smallest surface distance over a run, ``min_t min_j (||p_j - p_i|| - R_j - R_i)``
  per obstacle ``i`` over the robot spheres ``j`` (per step: ``hcbf.sim.surface_distances``).
* ``relative_velocity``: Eq. 16, ``v_rel = (p_ee - p_h)^T (v_ee - v_h) / ||p_ee - p_h||`` (m/s);
  negative when end effector and body part approach each other.
* ``roi_mask`` / ``table1_means``: Table 1 averages over the instances with ``d < 0.6 m`` or
  ``v_rel < 0``.
* ``hull_area``: area of the 2-D convex hull of (distance, v_rel) points (Fig. 10), in m * m/s.
* ``wilson_interval`` / ``clopper_pearson_interval``: confidence intervals of a violation rate.
"""

from __future__ import annotations

import math

import numpy as np


def rmse(errors: np.ndarray) -> float:
    """Root mean square of the Euclidean norm of ``errors`` (T, 3): ``sqrt(mean ||e_t||^2)``."""
    e = np.asarray(errors, dtype=float)
    if e.ndim == 1:
        e = e[:, None]
    if e.shape[0] == 0:
        return 0.0
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def surface_distance(
    sphere_positions: np.ndarray, sphere_radii: np.ndarray, obstacle_positions: np.ndarray, obstacle_radii: np.ndarray
) -> np.ndarray:
    """Per obstacle (k,): ``min_j ||p_j - p_i|| - R_j - R_i`` over robot spheres (m, 3)."""
    P = np.asarray(sphere_positions, dtype=float).reshape(-1, 3)
    O = np.asarray(obstacle_positions, dtype=float).reshape(-1, 3)
    d = np.linalg.norm(P[None, :, :] - O[:, None, :], axis=2)
    return (d - np.asarray(sphere_radii, dtype=float)[None, :] - np.asarray(obstacle_radii, dtype=float)[:, None]).min(
        axis=1
    )


def d_min(distances: np.ndarray) -> np.ndarray | float:
    """Smallest value over time of a distance series ``(T,)`` or ``(T, k)`` (per column)."""
    d = np.asarray(distances, dtype=float)
    if d.size == 0:
        return math.inf
    out = d.min(axis=0)
    return float(out) if np.ndim(out) == 0 else out


def relative_velocity(p_ee: np.ndarray, v_ee: np.ndarray, p_h: np.ndarray, v_h: np.ndarray) -> np.ndarray:
    """Eq. 16 for one sample (3,) or a series (T, 3); returns a float or (T,) array (m/s).

    Coincident points (zero distance) have no direction; they return 0.
    """
    dp = np.asarray(p_ee, dtype=float) - np.asarray(p_h, dtype=float)
    dv = np.asarray(v_ee, dtype=float) - np.asarray(v_h, dtype=float)
    dist = np.linalg.norm(dp, axis=-1)
    num = np.sum(dp * dv, axis=-1)
    out = np.divide(num, dist, out=np.zeros_like(num, dtype=float), where=dist > 0)
    return float(out) if np.ndim(out) == 0 else out


def roi_mask(distance: np.ndarray, v_rel: np.ndarray, d_max: float = 0.6, mode: str = "or") -> np.ndarray:
    """Table 1 uses ``d < d_max or v_rel < 0``; Fig. 10's ROI is ``d < d_max and v_rel < 0``."""
    d = np.asarray(distance, dtype=float)
    v = np.asarray(v_rel, dtype=float)
    if mode == "or":
        return (d < d_max) | (v < 0)
    if mode == "and":
        return (d < d_max) & (v < 0)
    raise ValueError(f"mode must be 'or' or 'and', got {mode!r}")


def table1_means(distance: np.ndarray, v_rel: np.ndarray, d_max: float = 0.6) -> tuple[float, float, int]:
    """Mean ``d`` and mean ``v_rel`` over the Table 1 instances, and how many there were.

    With no instance the means are NaN (reported as empty cells).
    """
    mask = roi_mask(distance, v_rel, d_max, "or")
    n = int(mask.sum())
    if n == 0:
        return math.nan, math.nan, 0
    return float(np.mean(np.asarray(distance)[mask])), float(np.mean(np.asarray(v_rel)[mask])), n


def hull_area(points: np.ndarray) -> float:
    """Area of the convex hull of 2-D ``points`` (N, 2); 0 for fewer than 3 or collinear points."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(np.unique(pts, axis=0)) < 3:
        return 0.0
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(pts).volume)  # in 2-D, "volume" is the area
    except QhullError:  # all points on a line
        return 0.0


def hull_vertices(points: np.ndarray) -> np.ndarray:
    """The hull polygon (closed: first vertex repeated) of 2-D ``points``, or an empty array."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(np.unique(pts, axis=0)) < 3:
        return np.zeros((0, 2))
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(pts)
    except QhullError:
        return np.zeros((0, 2))
    v = pts[hull.vertices]
    return np.vstack([v, v[:1]])


def _z(level: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(0.5 + level / 2.0))


def wilson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``successes / n``; (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    z = _z(level)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    if successes == 0:
        lo = 0.0
    if successes == n:
        hi = 1.0
    return lo, hi


def clopper_pearson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval of a binomial proportion; (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    from scipy.stats import beta

    alpha = 1.0 - level
    lo = 0.0 if successes == 0 else float(beta.ppf(alpha / 2, successes, n - successes + 1))
    hi = 1.0 if successes == n else float(beta.ppf(1 - alpha / 2, successes + 1, n - successes))
    return lo, hi


def paired_difference(a: list[float], b: list[float], level: float = 0.95) -> dict[str, float]:
    """Mean of ``a_i - b_i`` over paired runs, with a normal-approximation interval
    (``mean +- z sd / sqrt(n)``) and the count of pairs where ``a`` is larger."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    n = d.size
    if n == 0:
        return {"n": 0, "mean": float("nan"), "ci": [float("nan"), float("nan")], "a_larger": 0}
    mean = float(d.mean())
    half = _z(level) * float(d.std(ddof=1)) / np.sqrt(n) if n > 1 else float("nan")
    return {"n": int(n), "mean": mean, "ci": [mean - half, mean + half], "a_larger": int((d > 0).sum())}
