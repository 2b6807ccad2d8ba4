"""Eye-on-base calibration: synthetic ground truth with realistic noise, rendered ChArUco
images, the extrinsic file, FR3 flange poses, and ``hcbf calibrate``."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from hcbf.cli import main as hcbf_main
from services.perception.calibration import CalibrationError
from services.perception.calibration.board import BoardSpec, board_image, detect_board
from services.perception.calibration.extrinsic import load_extrinsic, save_extrinsic
from services.perception.calibration.flange import flange_pose
from services.perception.calibration.hand_eye import pose_error, solve_eye_to_hand
from services.perception.calibration.samples import capture_samples
from services.perception.calibration.synthetic import look_at_board, render_board_view, synthetic_views
from services.perception.deproject import Intrinsics
from shared.robot.model import RobotModel

K = Intrinsics(700.0, 700.0, 639.5, 359.5, 1280, 720)
SPEC = BoardSpec()
X_TRUE = pin.SE3(pin.exp3(np.array([2.2, -0.2, 0.3])), np.array([1.3, 0.25, 0.9])).homogeneous  # camera -> base
Y_TRUE = pin.SE3(pin.exp3(np.array([0.05, -0.1, 0.8])), np.array([0.01, -0.04, 0.05])).homogeneous  # flange -> board


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_synthetic_ground_truth_under_1mm_and_0p1deg_with_realistic_noise(seed):
    """20 views, 0.3 px corner noise (what ChArUco corner refinement achieves on an HD image),
    FR3 pose repeatability 0.1 mm / 0.01 deg."""
    rng = np.random.default_rng(seed)
    A, B, obs, _ = synthetic_views(rng, 20, X_TRUE, Y_TRUE, K, SPEC, pixel_noise=0.3)
    res = solve_eye_to_hand(A, B, observations=obs, K=K)
    dt, dr = pose_error(res.T_base_camera, X_TRUE)
    assert dt < 1e-3 and dr < 0.1, (dt, dr)
    assert res.reprojection_px < 0.6 and res.method == "park+reprojection"
    dt_y, dr_y = pose_error(res.T_flange_board, Y_TRUE)
    assert dt_y < 2e-3 and dr_y < 0.2


def test_opencv_solver_alone_and_the_pose_only_refinement():
    rng = np.random.default_rng(5)
    A, B, obs, _ = synthetic_views(rng, 20, X_TRUE, Y_TRUE, K, SPEC, pixel_noise=0.3)
    for method in ("park", "tsai", "daniilidis"):
        plain = solve_eye_to_hand(A, B, method=method, refine=False)
        assert pose_error(plain.T_base_camera, X_TRUE)[0] < 0.02  # cm-level: PnP depth noise
    pts = solve_eye_to_hand(A, B)
    assert pose_error(pts.T_base_camera, X_TRUE)[0] < 5e-3 and pts.method == "park+points"


def test_rendered_charuco_images():
    rng = np.random.default_rng(11)
    tex = board_image(SPEC)
    A, B, obs = [], [], []
    while len(A) < 12:
        Bt = look_at_board(rng, SPEC)
        o = detect_board(render_board_view(SPEC, K, Bt, rng, texture=tex), SPEC, K)
        if o is None:
            continue
        assert pose_error(o.T_cam_board, Bt)[0] < 3e-3  # single view
        noise = pin.SE3(pin.exp3(np.radians(rng.normal(0, 0.01, 3))), rng.normal(0, 1e-4, 3)).homogeneous
        A.append(X_TRUE @ Bt @ np.linalg.inv(Y_TRUE) @ noise)
        B.append(o.T_cam_board)
        obs.append(o)
    res = solve_eye_to_hand(A, B, observations=obs, K=K)
    dt, dr = pose_error(res.T_base_camera, X_TRUE)
    assert dt < 1e-3 and dr < 0.1, (dt, dr)


def test_no_board_in_the_image():
    assert detect_board(np.full((720, 1280), 128, np.uint8), SPEC, K) is None
    with pytest.raises(CalibrationError, match="empty"):
        detect_board(np.zeros((0, 0), np.uint8), SPEC, K)


def test_degenerate_and_too_few_samples_are_refused():
    T = np.eye(4)
    with pytest.raises(CalibrationError, match="at least 3"):
        solve_eye_to_hand([T, T], [T, T])
    shifted = [pin.SE3(np.eye(3), np.array([0.1 * i, 0.0, 0.0])).homogeneous for i in range(5)]
    with pytest.raises(CalibrationError, match="tilt the board"):
        solve_eye_to_hand(shifted, shifted)
    with pytest.raises(CalibrationError, match="unknown hand-eye method"):
        solve_eye_to_hand([T] * 3, [T] * 3, method="magic")


def test_flange_pose_is_the_fr3_forward_kinematics():
    model = RobotModel(spheres=[])
    q = np.array([0.1, -0.3, 0.2, -2.2, 0.1, 2.0, 0.785])
    T = flange_pose(q)
    np.testing.assert_allclose(T[:3, 3], model.compute(q).ee_position, atol=1e-12)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    with pytest.raises(CalibrationError):
        flange_pose([0.0] * 6)


def test_extrinsic_round_trip(tmp_path):
    p = save_extrinsic(tmp_path / "sub" / "e.yaml", X_TRUE, method="park", samples=20)
    np.testing.assert_allclose(load_extrinsic(p), X_TRUE, atol=1e-12)
    assert "written by `hcbf calibrate`" in p.read_text()


def fr3_samples(rng, n, X, Y):
    """Joint configurations whose board (on the flange) the camera sees: (qs, board poses)."""
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    qs, Bs = [], []
    while len(qs) < n:
        q = q0 + rng.uniform(-0.35, 0.35, 7)
        B = np.linalg.inv(X) @ flange_pose(q) @ Y
        if B[2, 3] < 0.4 or B[2, 2] < 0.3:  # behind the camera, or its back to the camera
            continue
        corners = np.array([[0, 0, 0], [0.2, 0, 0], [0, 0.28, 0], [0.2, 0.28, 0]]) @ B[:3, :3].T + B[:3, 3]
        uv = corners[:, :2] / corners[:, 2:3] * 700 + [639.5, 359.5]
        if (uv < 20).any() or (uv[:, 0] > 1260).any() or (uv[:, 1] > 700).any():
            continue
        qs.append(q)
        Bs.append(B)
    return qs, Bs


def test_capture_then_hcbf_calibrate_solve_writes_the_extrinsic_perception_loads(tmp_path, capsys):
    """The whole workflow with rendered images of a board on a simulated FR3's flange."""
    rng = np.random.default_rng(3)
    # a camera 1.1 m above the flange's workspace, looking down at it
    flange0 = flange_pose([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])[:3, 3]
    X = pin.SE3(
        np.column_stack([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), flange0 + [0.0, 0.0, 1.1]
    ).homogeneous
    Y = pin.SE3(np.eye(3), np.array([-0.1, -0.14, 0.01])).homogeneous  # board centred on the flange, facing along its z
    qs, Bs = fr3_samples(rng, 10, X, Y)
    tex = board_image(SPEC)
    images = iter([render_board_view(SPEC, K, B, rng, texture=tex) for B in Bs])
    q_iter = iter(qs)
    n = capture_samples(lambda: next(images, None), lambda: next(q_iter, None), tmp_path / "cap", K, SPEC,
                        count=10, log=lambda *_: None)
    assert n >= 6
    doc = json.loads((tmp_path / "cap" / "samples.json").read_text())
    assert doc["board"] == SPEC.as_dict() and len(doc["samples"]) == n
    out = tmp_path / "camera_to_base.yaml"
    assert hcbf_main(["calibrate", "solve", "--samples", str(tmp_path / "cap"), "--out", str(out),
                      "--json", str(tmp_path / "report.json")]) == 0
    assert "extrinsic written to" in capsys.readouterr().out
    dt, dr = pose_error(load_extrinsic(out), X)
    assert dt < 1e-3 and dr < 0.1, (dt, dr)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["residual_mm_rms"] < 1.0
    # and the rgbd source accepts it
    from services.perception.config import PerceptionConfig
    from shared.config import load_config

    cfg = load_config(PerceptionConfig, overrides=["source=rgbd", f"extrinsic_path={out}"], env={})
    from services.perception.calibration.extrinsic import load_extrinsic as le

    np.testing.assert_allclose(le(cfg.extrinsic_path), load_extrinsic(out))


def test_hcbf_calibrate_errors_and_board(tmp_path, capsys):
    assert hcbf_main(["calibrate", "solve", "--samples", str(tmp_path)]) == 2
    assert "no samples file" in capsys.readouterr().err
    assert hcbf_main(["calibrate", "board", "--out", str(tmp_path / "b.png"), "--dpi", "100"]) == 0
    import cv2

    img = cv2.imread(str(tmp_path / "b.png"), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (round(0.28 / 0.0254 * 100), round(0.2 / 0.0254 * 100))


def test_hcbf_calibrate_synthetic(tmp_path):
    out = tmp_path / "syn.json"
    assert hcbf_main(["calibrate", "synthetic", "--views", "15", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["park+reprojection"]["error_mm"] < 1.0 and rep["park+reprojection"]["error_deg"] < 0.1
