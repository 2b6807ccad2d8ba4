"""Deprojection: 2D keypoints + an aligned depth image -> 3D points (camera, then base frame).

For each keypoint ``(u, v)`` the depth is read from a square patch around it, not from one
pixel (depth images have holes, flying pixels at edges and noise):

1. **valid pixels**: finite, > 0 and within ``[z_min, z_max]`` (0 and NaN are the "no depth"
   codes of RealSense / ZED / OpenCV devices). Fewer than ``min_valid_fraction`` of the patch
   -> the keypoint is invalid (a hole).
2. **the depth**: the patch median for body parts wider than the patch (head, torso), a low
   percentile (``thin_percentile``) for thin parts (wrists, hands, elbows) whose patch is
   partly background: the low percentile picks the near surface (the limb), the median
   would pick whatever covers more of the patch, often the wall behind the hand.
3. **plausibility**: at least ``min_support`` of the valid pixels must lie within
   ``support_tol_m`` of the chosen depth (a real surface, not a value between a foreground
   and a background cluster at an edge); otherwise invalid.

Then the pinhole model (rectified, undistorted images, the intrinsics of the *colour* stream
the depth is aligned to): ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``; the camera frame
is OpenCV's optical frame (x right, y down, z forward) and the eye-on-base extrinsic
``T_base_camera`` (``services.perception.calibration``) maps it to the robot base frame.

Invalid keypoints come out as NaN rows with ``valid[i] = False`` (and a reason); nothing
downstream ever turns a NaN into a published position (the tracker skips them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from shared.config_fields import bounded

__all__ = [
    "DeprojectConfig",
    "DeprojectReason",
    "Deprojection",
    "Intrinsics",
    "deproject_keypoints",
    "deproject_pixels",
    "drop_implausible_bones",
    "measurement_covariance",
    "sample_depth",
    "transform_points",
]

class DeprojectReason(StrEnum):
    """Why a keypoint has no 3D point, or ``OK`` (``Deprojection.reasons``)."""

    OK = "ok"
    LOW_CONFIDENCE = "low_confidence"
    OUTSIDE = "outside"  # the pixel is not in the image
    HOLE = "hole"  # too few valid depth pixels in the patch
    AMBIGUOUS = "ambiguous"  # no surface at the chosen depth (an edge)
    BONE = "bone"  # too far from its parent (drop_implausible_bones reports indices, not this)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the (colour) image the depth is aligned to, pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            raise ValueError(f"intrinsics must be finite numbers, got {vals}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be > 0, got {self.width}x{self.height}")

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another resolution (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height
        )

    def as_dict(self) -> dict[str, float | int]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict) -> Intrinsics:
        try:
            return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]), int(d["height"]))
        except KeyError as exc:
            raise ValueError(f"intrinsics need fx, fy, cx, cy, width, height; missing {exc.args[0]!r}") from None


#: Keypoints treated as thin (low percentile instead of the median).
DEFAULT_THIN = [
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hand", "right_hand", "left_handtip", "right_handtip",
    "left_index", "right_index", "left_pinky", "right_pinky", "left_thumb", "right_thumb",
]


@dataclass
class DeprojectConfig:
    """How keypoint depths are read (``depth`` section of the perception config)."""

    #: Half size of the square depth patch, pixels at 640 px image width (scaled with the width).
    patch_radius_px: int = bounded(4, ge=0, le=50, unit="px")
    #: Fewer valid pixels than this fraction of the patch: a hole, the keypoint is invalid.
    min_valid_fraction: float = bounded(0.2, ge=0.0, le=1.0)
    #: Percentile used for thin parts (``thin_keypoints``); the median (50) for the others.
    thin_percentile: float = bounded(10.0, ge=0.0, le=50.0)
    thin_keypoints: list[str] = field(default_factory=lambda: list(DEFAULT_THIN))
    #: Plausible depth range of a person, m.
    z_min: float = bounded(0.25, gt=0.0, unit="m")
    z_max: float = bounded(6.0, gt=0.0, unit="m")
    #: A chosen depth must be supported by this fraction of the valid pixels within support_tol_m.
    min_support: float = bounded(0.25, ge=0.0, le=1.0)
    support_tol_m: float = bounded(0.05, ge=0.0, unit="m")
    #: Keypoints below this 2D confidence are not deprojected.
    min_keypoint_confidence: float = bounded(0.5, ge=0.0, le=1.0)
    #: Depth noise model for the tracker: sigma_z = depth_noise_a + depth_noise_b * z^2 (m).
    depth_noise_a: float = bounded(0.005, ge=0.0, unit="m")
    depth_noise_b: float = bounded(0.004, ge=0.0, unit="1/m")
    #: Keypoint pixel noise of the pose model (px), for sigma_x, sigma_y = px * z / f.
    pixel_noise_px: float = bounded(3.0, ge=0.0, unit="px")
    #: Bones longer than this (m) make their outer keypoint invalid (0 disables the check).
    max_bone_m: float = bounded(0.6, ge=0.0, unit="m", note="(0 disables the check)")

    def validate(self) -> None:
        if not self.z_min < self.z_max:
            raise ValueError(f"need z_min < z_max, got {self.z_min}, {self.z_max}")


@dataclass
class Deprojection:
    """3D keypoints from one image: ``points`` (K, 3) m, NaN where ``valid`` is False."""

    names: list[str]
    points: np.ndarray
    valid: np.ndarray
    confidences: np.ndarray
    reasons: list[DeprojectReason]
    depths: np.ndarray  # (K,) the chosen depth, NaN where none


def sample_depth(
    depth_m: np.ndarray, u: float, v: float, radius: int, percentile: float, cfg: DeprojectConfig
) -> tuple[float, DeprojectReason]:
    """Depth at ``(u, v)`` from the patch (``nan`` and a reason when there is none)."""
    h, w = depth_m.shape
    if not (math.isfinite(u) and math.isfinite(v)) or not (0 <= u <= w - 1 and 0 <= v <= h - 1):
        return math.nan, DeprojectReason.OUTSIDE
    ui, vi = int(round(u)), int(round(v))
    patch = depth_m[max(0, vi - radius) : vi + radius + 1, max(0, ui - radius) : ui + radius + 1]
    n = (2 * radius + 1) ** 2  # the full patch: pixels outside the image count as holes
    with np.errstate(invalid="ignore"):
        good = patch[np.isfinite(patch) & (patch >= cfg.z_min) & (patch <= cfg.z_max)]
    if good.size == 0 or good.size < cfg.min_valid_fraction * n:
        return math.nan, DeprojectReason.HOLE
    z = float(np.percentile(good, percentile)) if percentile != 50.0 else float(np.median(good))
    support = np.count_nonzero(np.abs(good - z) <= cfg.support_tol_m) / good.size
    if support < cfg.min_support:
        return math.nan, DeprojectReason.AMBIGUOUS
    return z, DeprojectReason.OK


def deproject_pixels(uv: np.ndarray, z: np.ndarray, K: Intrinsics) -> np.ndarray:
    """Pinhole deprojection of pixels ``uv`` (N, 2) at depths ``z`` (N,) -> (N, 3) camera frame."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    x = (uv[:, 0] - K.cx) * z / K.fx
    y = (uv[:, 1] - K.cy) * z / K.fy
    return np.stack([x, y, z], axis=1)


def deproject_keypoints(
    names: Sequence[str],
    uv: np.ndarray,
    confidences: np.ndarray,
    depth_m: np.ndarray,
    K: Intrinsics,
    cfg: DeprojectConfig | None = None,
) -> Deprojection:
    """3D keypoints in the camera frame from 2D keypoints and an aligned depth image (metres)."""
    cfg = cfg or DeprojectConfig()
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2 or depth_m.size == 0:
        raise ValueError(f"depth must be a non-empty 2D image, got shape {depth_m.shape}")
    if depth_m.shape != (K.height, K.width):
        raise ValueError(f"depth is {depth_m.shape[1]}x{depth_m.shape[0]}, intrinsics are for {K.width}x{K.height}")
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    conf = np.asarray(confidences, dtype=np.float64).reshape(-1)
    k = len(names)
    if uv.shape[0] != k or conf.shape[0] != k:
        raise ValueError(f"{k} names but {uv.shape[0]} pixels and {conf.shape[0]} confidences")
    radius = max(0, int(round(cfg.patch_radius_px * K.width / 640.0)))
    thin = set(cfg.thin_keypoints)
    z = np.full(k, np.nan)
    reasons = []
    for i, name in enumerate(names):
        if not (math.isfinite(conf[i]) and conf[i] >= cfg.min_keypoint_confidence):
            reasons.append(DeprojectReason.LOW_CONFIDENCE)
            continue
        pct = cfg.thin_percentile if name in thin else 50.0
        z[i], why = sample_depth(depth_m, uv[i, 0], uv[i, 1], radius, pct, cfg)
        reasons.append(why)
    valid = np.isfinite(z)
    pts = np.full((k, 3), np.nan)
    if valid.any():
        pts[valid] = deproject_pixels(uv[valid], z[valid], K)
    conf_out = np.where(valid, np.clip(np.nan_to_num(conf), 0.0, 1.0), 0.0)
    return Deprojection(list(names), pts, valid, conf_out, reasons, z)


def measurement_covariance(points_cam: np.ndarray, K: Intrinsics, cfg: DeprojectConfig) -> np.ndarray:
    """(N, 3, 3) covariance of deprojected points, camera frame (pixel noise + depth noise).

    ``sigma_z = a + b z^2`` (stereo / structured-light depth noise grows with z^2); the lateral
    error is the pixel noise at that depth, plus the depth error through the ray direction.
    """
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    z = np.where(np.isfinite(p[:, 2]), p[:, 2], 1.0)
    sz = cfg.depth_noise_a + cfg.depth_noise_b * z**2
    sx = cfg.pixel_noise_px * z / K.fx
    sy = cfg.pixel_noise_px * z / K.fy
    ray = np.stack([p[:, 0] / z, p[:, 1] / z, np.ones_like(z)], axis=1)  # d p / d z
    ray = np.where(np.isfinite(ray), ray, 0.0)
    cov = np.zeros((len(p), 3, 3))
    cov[:, 0, 0] = sx**2
    cov[:, 1, 1] = sy**2
    cov += (sz**2)[:, None, None] * ray[:, :, None] * ray[:, None, :]
    return cov


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``T @ [p; 1]`` for points (N, 3); NaN rows stay NaN."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


#: (inner, outer) keypoints of the bones checked for length; the outer one is dropped.
BONES: tuple[tuple[str, str], ...] = (
    ("neck", "head"), ("neck", "nose"), ("neck", "left_shoulder"), ("neck", "right_shoulder"),
    ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"), ("left_wrist", "left_hand"),
    ("left_hand", "left_handtip"),
    ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"), ("right_wrist", "right_hand"),
    ("right_hand", "right_handtip"),
)


def drop_implausible_bones(names: Sequence[str], points: np.ndarray, max_bone_m: float) -> list[int]:
    """Invalidate (NaN) keypoints too far from their parent along the skeleton.

    A wrist deprojected onto the wall behind it is metres from its elbow; dropping it (a
    dropout the tracker bridges) is safer than publishing a hand where there is none. Bones
    are checked from the neck outwards; when a parent is missing (or was just dropped), the
    child is checked against the nearest valid ancestor with ``max_bone_m`` per bone in
    between, so a hand on the wall is caught even when its wrist is too. Returns the indices
    dropped.
    """
    if max_bone_m <= 0:
        return []
    index = {n: i for i, n in enumerate(names)}
    parent = {b: a for a, b in BONES}
    dropped = []

    def ok(i: int) -> bool:
        return bool(np.isfinite(points[i]).all())

    for _, child in BONES:
        ib = index.get(child)
        if ib is None or not ok(ib):
            continue
        hops, anc = 1, parent.get(child)
        while anc is not None and (index.get(anc) is None or not ok(index[anc])):
            anc, hops = parent.get(anc), hops + 1
        if anc is None:
            continue
        if np.linalg.norm(points[ib] - points[index[anc]]) > max_bone_m * hops:
            points[ib] = np.nan
            dropped.append(ib)
    return dropped
