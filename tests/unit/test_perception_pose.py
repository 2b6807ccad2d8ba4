"""The CPU pose model (MediaPipe BlazePose, optional extra ``pose``) on a real photograph.

``skimage.data.astronaut()`` (shipped inside scikit-image) against the hand-labelled pixels
in tests/fixtures/perception/astronaut_labels.json. Skipped, saying why, when the extra is
not installed (scripts/test.sh installs it, so CI runs these).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from services.perception.body_model import KEYPOINTS
from services.perception.pose import (
    BLAZEPOSE_NAMES,
    POSE_EXTRA_HINT,
    PoseModelUnavailable,
    blazepose_to_canonical,
    make_pose_model,
)

LABELS = json.loads((Path(__file__).resolve().parents[1] / "fixtures" / "perception" / "astronaut_labels.json").read_text())


def _have(mod: str) -> bool:
    try:
        __import__(mod)
    except ImportError:
        return False
    return True


needs_pose = pytest.mark.skipif(
    not (_have("mediapipe") and _have("skimage")),
    reason=f"the pose model extra is not installed: {POSE_EXTRA_HINT} (scikit-image for the photo comes with it)",
)


@pytest.fixture(scope="module")
def astronaut_pose():
    import skimage.data

    model = make_pose_model("mediapipe", static_image_mode=True)
    try:
        poses = model.detect(skimage.data.astronaut())
    finally:
        model.close()
    return poses


@needs_pose
def test_finds_the_nose_and_wrists_on_the_astronaut_photo(astronaut_pose):
    assert len(astronaut_pose) == 1
    pose = astronaut_pose[0]
    for name, label in LABELS["keypoints"].items():
        u, v, conf = pose.get(name)
        err = float(np.hypot(u - label["uv"][0], v - label["uv"][1]))
        assert err <= label["tol_px"], f"{name}: {err:.1f} px from the label {label['uv']} (tolerance {label['tol_px']})"
        if label["visible"]:
            assert conf > 0.3 if "wrist" in name else conf > 0.9, (name, conf)
    # the occluded wrist is found where it must be, but the model knows it does not see it
    assert pose.get("left_wrist")[2] < 0.5


@needs_pose
def test_runs_offline_from_the_wheel_without_downloading():
    """model_complexity=1 only: its TFLite models ship in the wheel (0 and 2 would download)."""
    import mediapipe

    root = Path(mediapipe.__file__).parent / "modules"
    assert (root / "pose_landmark" / "pose_landmark_full.tflite").is_file()
    assert (root / "pose_detection" / "pose_detection.tflite").is_file()
    from services.perception.pose import mediapipe_pose

    assert "model_complexity=1" in Path(mediapipe_pose.__file__).read_text()


@needs_pose
def test_video_mode_on_an_empty_image_finds_nobody():
    model = make_pose_model("mediapipe")
    try:
        assert model.detect(np.full((480, 640, 3), 127, np.uint8)) == []
        with pytest.raises(ValueError, match="RGB uint8"):
            model.detect(np.zeros((480, 640), np.uint8))
    finally:
        model.close()


def test_missing_mediapipe_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)
    with pytest.raises(PoseModelUnavailable, match=r"pip install -e '\.\[pose\]'"):
        make_pose_model("mediapipe")
    with pytest.raises(ValueError, match="unknown pose model"):
        make_pose_model("openpose")


def test_blazepose_landmarks_map_to_canonical_keypoints():
    P = np.full((33, 3), np.nan)
    C = np.zeros(33)

    def put(name, p, c=0.9):
        P[BLAZEPOSE_NAMES.index(name)] = p
        C[BLAZEPOSE_NAMES.index(name)] = c

    put("nose", [0.0, -0.5, 1.9])
    put("left_shoulder", [0.2, -0.3, 2.0])
    put("right_shoulder", [-0.2, -0.3, 2.0], 0.7)
    put("left_hip", [0.1, 0.2, 2.0])
    put("right_hip", [-0.1, 0.2, 2.0])
    put("left_index", [0.3, 0.1, 1.7])
    put("left_pinky", [0.32, 0.1, 1.72])
    pts, conf = blazepose_to_canonical(P, C, KEYPOINTS)
    k = {n: i for i, n in enumerate(KEYPOINTS)}
    np.testing.assert_allclose(pts[k["neck"]], [0.0, -0.3, 2.0])
    assert conf[k["neck"]] == pytest.approx(0.7)  # the weaker of the two shoulders
    np.testing.assert_allclose(pts[k["pelvis"]], [0.0, 0.2, 2.0])
    np.testing.assert_allclose(pts[k["left_hand"]], [0.31, 0.1, 1.71])
    np.testing.assert_allclose(pts[k["left_handtip"]], [0.3, 0.1, 1.7])
    # no ears: the head is 9 cm behind the nose along the viewing ray
    nose = np.array([0.0, -0.5, 1.9])
    np.testing.assert_allclose(pts[k["head"]], nose + 0.09 * nose / np.linalg.norm(nose))
    assert np.isnan(pts[k["right_hand"]]).all() and conf[k["right_hand"]] == 0.0


@needs_pose
def test_rgbd_pipeline_on_the_photo_with_synthetic_depth_puts_the_nose_where_it_is():
    """The photo as the colour image of an RGB-D frame (person 1.2 m away, wall at 2.5 m):
    the nose comes out of the whole pipeline at the deprojected hand-labelled pixel."""
    import cv2
    import skimage.data

    from services.perception.deproject import Intrinsics
    from services.perception.rgbd.frame import RgbdFrame
    from services.perception.rgbd.pipeline import RgbdPipeline

    img = skimage.data.astronaut()
    mask = np.zeros(img.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.array(LABELS["person_polygon"], np.int32)], 1)
    depth = np.where(mask > 0, 1.2, 2.5).astype(np.float32)
    K = Intrinsics(500.0, 500.0, 255.5, 255.5, 512, 512)
    pipe = RgbdPipeline(make_pose_model("mediapipe", static_image_mode=True), np.eye(4))
    t0 = 1_700_000_000_000_000_000
    for i in range(3):
        pipe.process(RgbdFrame(t0 + i * 33_000_000, img, depth, K))
    f = pipe.frame(t0 + 2 * 33_000_000)
    u, v = LABELS["keypoints"]["nose"]["uv"]
    expected = np.array([(u - K.cx) * 1.2 / K.fx, (v - K.cy) * 1.2 / K.fy, 1.2])
    nose = f.keypoints[f.keypoint_names.index("nose")]
    assert np.linalg.norm(nose - expected) < LABELS["keypoints"]["nose"]["tol_px"] * 1.2 / K.fx + 0.01
    assert f.priorities[f.names.index("head")] == 0 and np.isfinite(f.positions).all()
    pipe.pose.close()
