"""Deprojection of 2D keypoints with synthetic depth images of known geometry (holes, edges)."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.deproject import (
    DeprojectConfig,
    DeprojectReason,
    Intrinsics,
    deproject_keypoints,
    deproject_pixels,
    drop_implausible_bones,
    measurement_covariance,
    transform_points,
)

R = DeprojectReason

K = Intrinsics(600.0, 600.0, 319.5, 239.5, 640, 480)


def plane(z: float) -> np.ndarray:
    return np.full((480, 640), z, dtype=np.float32)


def test_pinhole_round_trip():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-0.7, 0.7, 50), rng.uniform(0.5, 4, 50)])
    uv = pts[:, :2] / pts[:, 2:3] * [K.fx, K.fy] + [K.cx, K.cy]
    np.testing.assert_allclose(deproject_pixels(uv, pts[:, 2], K), pts, atol=1e-12)


def test_plane_at_known_depth():
    uv = np.array([[100.0, 100.0], [319.5, 239.5], [600.0, 400.0]])
    d = deproject_keypoints(["nose", "neck", "left_hip"], uv, np.ones(3), plane(1.5), K)
    assert d.valid.all() and d.reasons == [R.OK] * 3 and d.reasons[0] is R.OK
    assert d.reasons == ["ok"] * 3  # the values are the strings they always were
    np.testing.assert_allclose(d.points[:, 2], 1.5, atol=1e-6)
    np.testing.assert_allclose(d.points[1], [0.0, 0.0, 1.5], atol=1e-6)
    np.testing.assert_allclose(d.points[0, 0], (100 - K.cx) * 1.5 / K.fx, atol=1e-6)


def test_tilted_plane_and_sphere_geometry():
    """A sphere of radius 0.2 m at 1.2 m: the centre pixel's depth is the front surface."""
    v, u = np.mgrid[0:480, 0:640]
    x, y = (u - K.cx) / K.fx, (v - K.cy) / K.fy
    # ray-sphere intersection, centre (0, 0, 1.2), radius 0.2; background 3 m
    a = x**2 + y**2 + 1
    b = -2 * 1.2
    c = 1.2**2 - 0.2**2
    disc = b**2 - 4 * a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    depth = np.where(disc > 0, t, 3.0).astype(np.float32)
    d = deproject_keypoints(["nose"], [[K.cx, K.cy]], [1.0], depth, K)
    assert d.points[0, 2] == pytest.approx(1.0, abs=2e-3)


def test_holes_are_invalid_not_zero():
    depth = plane(1.0)
    depth[200:260, 300:340] = 0.0  # RealSense "no depth"
    depth[100:140, 100:140] = np.nan  # NaN holes
    d = deproject_keypoints(["nose", "neck", "left_hip"], [[320, 230], [120, 120], [500, 300]], np.ones(3), depth, K)
    assert d.reasons == [R.HOLE, R.HOLE, R.OK]
    assert np.isnan(d.points[:2]).all() and np.isfinite(d.points[2]).all()
    assert d.confidences[:2].tolist() == [0.0, 0.0]


def test_partial_holes_use_the_remaining_pixels():
    depth = plane(2.0)
    rng = np.random.default_rng(1)
    depth[rng.random(depth.shape) < 0.6] = 0.0  # 60 % missing, 40 % valid > min_valid_fraction
    d = deproject_keypoints(["neck"], [[320, 240]], [1.0], depth, K)
    assert d.valid[0] and d.points[0, 2] == pytest.approx(2.0)


def test_thin_part_at_an_edge_takes_the_near_surface():
    """A 3 px wide forearm at 1.0 m in front of a wall at 2.5 m: the wrist's patch is mostly
    wall. The median would put the wrist on the wall; the low percentile keeps it on the arm."""
    depth = plane(2.5)
    depth[:, 319:322] = 1.0
    uv = [[320.0, 240.0]]
    thin = deproject_keypoints(["left_wrist"], uv, [1.0], depth, K)
    assert thin.valid[0] and thin.points[0, 2] == pytest.approx(1.0)
    wide = deproject_keypoints(["neck"], uv, [1.0], depth, K)  # median: the wall, as designed
    assert wide.points[0, 2] == pytest.approx(2.5)


def test_edge_between_two_surfaces_without_support_is_ambiguous():
    """Flying pixels at a depth discontinuity: a ramp of values, no surface to support the median."""
    depth = plane(1.0)
    depth[:, 316:325] = np.linspace(1.0, 3.0, 9, dtype=np.float32)  # interpolated edge pixels
    depth[:, 325:] = 3.0
    cfg = DeprojectConfig(patch_radius_px=4, min_support=0.5, support_tol_m=0.05)
    d = deproject_keypoints(["neck"], [[320.0, 240.0]], [1.0], depth, K, cfg)
    assert d.reasons == [R.AMBIGUOUS] and not d.valid[0]


def test_out_of_range_low_confidence_and_outside_the_image():
    depth = plane(9.0)  # beyond z_max: not a person
    d = deproject_keypoints(["neck"], [[320, 240]], [1.0], depth, K)
    assert d.reasons == [R.HOLE]
    d = deproject_keypoints(["neck", "nose", "left_hip", "right_hip"],
                            [[320, 240], [-5, 10], [700, 10], [np.nan, 3]], [0.2, 1, 1, 1], plane(1.0), K)
    assert d.reasons == [R.LOW_CONFIDENCE, R.OUTSIDE, R.OUTSIDE, R.OUTSIDE]
    assert not np.isfinite(d.points).any()


def test_image_edge_patch_counts_missing_pixels():
    d = deproject_keypoints(["neck"], [[0.0, 0.0]], [1.0], plane(1.0), K)
    assert d.valid[0]  # a quarter of the patch is inside: > min_valid_fraction


@pytest.mark.parametrize("shape", [(240, 320), (0, 0), (480,)])
def test_wrong_size_depth_is_an_error(shape):
    with pytest.raises(ValueError):
        deproject_keypoints(["neck"], [[10, 10]], [1.0], np.zeros(shape, np.float32), K)


def test_bone_check_drops_a_wrist_on_the_wall():
    names = ["left_shoulder", "left_elbow", "left_wrist"]
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.3, 1.0], [0.0, 0.5, 2.5]])
    dropped = drop_implausible_bones(names, pts, 0.6)
    assert dropped == [2] and np.isnan(pts[2]).all() and np.isfinite(pts[:2]).all()


def test_bone_check_uses_the_nearest_valid_ancestor():
    names = ["left_elbow", "left_wrist", "left_hand", "left_handtip"]
    pts = np.array([[0.0, 0.3, 1.0], [0.0, 0.5, 2.5], [0.0, 0.55, 2.5], [0.0, 0.4, 1.2]])
    dropped = drop_implausible_bones(names, pts, 0.6)
    assert dropped == [1, 2]  # the hand is checked against the elbow, 2 bones away
    assert np.isfinite(pts[3]).all()  # the hand tip is within 3 bones of the elbow


def test_covariance_grows_with_depth_and_along_the_ray():
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0]])
    cov = measurement_covariance(pts, K, DeprojectConfig())
    assert cov[1, 2, 2] > 5 * cov[0, 2, 2]
    assert cov[0, 2, 2] > cov[0, 0, 0]
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_transform_points_to_base():
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # optical frame -> x forward, z up
    T[:3, 3] = [0.1, 0.2, 1.0]
    out = transform_points(T, [[0.0, 0.0, 2.0], [np.nan, np.nan, np.nan]])
    np.testing.assert_allclose(out[0], [2.1, 0.2, 1.0])
    assert np.isnan(out[1]).all()
