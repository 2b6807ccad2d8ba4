"""Eye-on-base (eye-to-hand) calibration: where the camera is in the robot base frame.

Arrangement: the camera is fixed; a ChArUco board is held by the robot (rigidly on the
flange). For every sample ``i`` the robot's flange pose ``A_i = T_base_flange`` comes from the
bridge's joint state through the FR3 forward kinematics (``flange.flange_pose``), the board
pose ``B_i = T_camera_board`` from the camera image (``board.detect_board``). The unknowns are
``X = T_base_camera`` (what perception needs) and ``Y = T_flange_board`` (a by-product)::

    A_i Y = X B_i        for every i

solved by ``hand_eye.solve_eye_to_hand`` (OpenCV's hand-eye solver, then a joint
least-squares refinement of ``X`` and ``Y`` on the board corners' reprojection error).

The result is written as an **extrinsic file** (YAML, ``extrinsic.save_extrinsic``) that the
``zed`` and ``rgbd`` sources load (``extrinsic.load_extrinsic``); ``hcbf calibrate`` drives it
all (capture and solve of a sample directory: ``samples``; a known ground truth to check the
solver against: ``synthetic``). Frames: the camera frame is OpenCV's optical frame (x right,
y down, z forward), the one both sources deliver their 3D points in. Poses are 4x4
homogeneous matrices at the interfaces, ``pinocchio.SE3`` inside.
"""

from __future__ import annotations

__all__ = ["CalibrationError"]


class CalibrationError(ValueError):
    """Calibration cannot be computed (too few samples, no board found, degenerate motion)."""
