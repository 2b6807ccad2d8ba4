"""The eye-to-hand solve: ``X = T_base_camera`` and ``Y = T_flange_board`` from ``A_i Y = X B_i``.

Two steps (:func:`solve_eye_to_hand`):

1. OpenCV's hand-eye solver in the eye-to-hand arrangement: ``cv2.calibrateHandEye`` fed the
   *inverted* robot poses (base -> flange) and the board poses returns camera -> base
   (``method=`` Park-Martin by default, passed as a keyword). Needs OpenCV 4.x or >= 5.1
   (the 5.0.0.93 wheels lack ``calibrateHandEye``).
2. A joint Levenberg-Marquardt refinement of ``X`` and ``Y`` (``scipy.optimize.least_squares``,
   both perturbed on the right, ``X exp6(xi_X)``, ``Y exp6(xi_Y)``) that minimises the
   reprojection error of every detected board corner through the chain ``K X^-1 A_i Y P_j``
   (when the corners are known), or the 3D distance between the board points seen through
   the robot and through the camera (when only poses are). The reprojection form is the
   maximum likelihood estimate for pixel noise: PnP poses are much less certain along the
   viewing ray than across it, which the closed-form solvers ignore.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..deproject import Intrinsics
from . import CalibrationError
from .board import BoardObservation, camera_matrix

__all__ = ["HAND_EYE_METHODS", "HandEyeResult", "pose_error", "solve_eye_to_hand"]

HAND_EYE_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")


@dataclass
class HandEyeResult:
    """The solved poses (4x4), how they were found, and how well the two chains agree."""

    T_base_camera: np.ndarray
    T_flange_board: np.ndarray
    method: str
    samples: int
    #: Per-sample disagreement of the two chains at the board origin (m, deg).
    residual_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reprojection_px: float = math.nan
    initial_T_base_camera: np.ndarray | None = None

    @property
    def rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.residual_m**2))) if len(self.residual_m) else math.nan

    @property
    def rms_deg(self) -> float:
        return float(np.sqrt(np.mean(self.residual_deg**2))) if len(self.residual_deg) else math.nan


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error in m, rotation error in degrees) between two poses."""
    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    dr = float(np.degrees(np.linalg.norm(pin.log3(T_est[:3, :3] @ T_true[:3, :3].T))))
    return dt, dr


def _apply(T: pin.SE3, points: np.ndarray) -> np.ndarray:
    """``T p`` for each row ``p`` of ``points`` (N, 3)."""
    return points @ T.rotation.T + T.translation


def _project(Km: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of camera-frame points (N, 3); depths clamped to 1 um (behind = far off)."""
    z = np.maximum(p[:, 2], 1e-6)[:, None]
    return p[:, :2] / z * [Km[0, 0], Km[1, 1]] + [Km[0, 2], Km[1, 2]]


def _average_pose(Ts: Sequence[pin.SE3]) -> pin.SE3:
    """Chordal mean of the rotations (the rotation nearest their sum), mean of the translations."""
    R = Rotation.from_matrix([T.rotation for T in Ts]).mean().as_matrix()
    return pin.SE3(R, np.mean([T.translation for T in Ts], axis=0))


def _refine(X: pin.SE3, Y: pin.SE3, residual: Callable[[pin.SE3, pin.SE3], np.ndarray]) -> tuple[pin.SE3, pin.SE3]:
    """``X exp6(xi_X)``, ``Y exp6(xi_Y)`` minimising ``|residual(X', Y')|^2`` (Levenberg-Marquardt)."""
    fit = least_squares(lambda xi: residual(X * pin.exp6(xi[:6]), Y * pin.exp6(xi[6:])), np.zeros(12), method="lm")
    return X * pin.exp6(fit.x[:6]), Y * pin.exp6(fit.x[6:])


def solve_eye_to_hand(
    T_base_flange: Sequence[np.ndarray],
    T_cam_board: Sequence[np.ndarray],
    *,
    method: str = "park",
    observations: Sequence[BoardObservation] | None = None,
    K: Intrinsics | np.ndarray | None = None,
    refine: bool = True,
    board_points: np.ndarray | None = None,
) -> HandEyeResult:
    """``T_base_camera`` from robot poses and board poses (eye-to-hand, see the module doc)."""
    import cv2

    A = [pin.SE3(np.asarray(T, dtype=np.float64)) for T in T_base_flange]
    B = [pin.SE3(np.asarray(T, dtype=np.float64)) for T in T_cam_board]
    n = len(A)
    if n != len(B):
        raise CalibrationError(f"{n} robot poses but {len(B)} board poses")
    if n < 3:
        raise CalibrationError(f"need at least 3 samples (10-20 recommended), got {n}")
    if method not in HAND_EYE_METHODS:
        raise CalibrationError(f"unknown hand-eye method {method!r}; choose one of {', '.join(HAND_EYE_METHODS)}")
    rot_spread = max(pose_error(A[i].homogeneous, A[0].homogeneous)[1] for i in range(n))
    if rot_spread < 5.0:
        raise CalibrationError(
            f"the robot poses differ by at most {rot_spread:.1f} deg of rotation: tilt the board (rotate the "
            "flange about two different axes by 20-40 deg) between samples"
        )
    if not hasattr(cv2, "calibrateHandEye"):
        raise CalibrationError(f"OpenCV {cv2.__version__} has no calibrateHandEye (5.0.0.x wheels lack it; use 4.x or >= 5.1)")
    Ainv = [T.inverse() for T in A]
    R_hand, t_hand = cv2.calibrateHandEye(
        R_gripper2base=[T.rotation for T in Ainv],
        t_gripper2base=[T.translation.reshape(3, 1) for T in Ainv],
        R_target2cam=[T.rotation for T in B],
        t_target2cam=[T.translation.reshape(3, 1) for T in B],
        method=getattr(cv2, f"CALIB_HAND_EYE_{method.upper()}"),
    )
    R_hand, t_hand = np.asarray(R_hand, dtype=np.float64), np.asarray(t_hand, dtype=np.float64).reshape(3)
    if not (np.isfinite(R_hand).all() and np.isfinite(t_hand).all()):
        raise CalibrationError("the hand-eye solver returned non-finite values (degenerate motion?)")
    X = pin.SE3(Rotation.from_matrix(R_hand).as_matrix(), t_hand)  # the nearest rotation
    X0 = X.homogeneous
    Y = _average_pose([Ainv[i] * X * B[i] for i in range(n)])
    label = method
    if refine:
        if observations is not None and K is not None:
            if len(observations) != n:
                raise CalibrationError(f"{n} samples but {len(observations)} observations")
            Km = camera_matrix(K)
            obj = [np.asarray(o.object_points, dtype=np.float64) for o in observations]
            pix = [np.asarray(o.corners_px, dtype=np.float64) for o in observations]

            def reprojection(Xp: pin.SE3, Yp: pin.SE3) -> np.ndarray:
                Xinv = Xp.inverse()
                return np.concatenate([(_project(Km, _apply(Xinv * A[i] * Yp, obj[i])) - pix[i]).ravel()
                                       for i in range(n)])

            X, Y = _refine(X, Y, reprojection)
            label += "+reprojection"
        else:
            P = board_points if board_points is not None else np.array(
                [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]], dtype=np.float64
            )

            def points(Xp: pin.SE3, Yp: pin.SE3) -> np.ndarray:
                return np.concatenate([(_apply(Xp * B[i], P) - _apply(A[i] * Yp, P)).ravel() for i in range(n)])

            X, Y = _refine(X, Y, points)
            label += "+points"
    res_m, res_deg = [], []
    for i in range(n):
        dt, dr = pose_error((X * B[i]).homogeneous, (A[i] * Y).homogeneous)
        res_m.append(dt)
        res_deg.append(dr)
    reproj = math.nan
    if observations is not None and K is not None:
        Km = camera_matrix(K)
        Xinv = X.inverse()
        errs = [np.sum((_project(Km, _apply(Xinv * A[i] * Y, o.object_points)) - o.corners_px) ** 2, axis=1)
                for i, o in enumerate(observations)]
        reproj = float(np.sqrt(np.mean(np.concatenate(errs))))
    return HandEyeResult(X.homogeneous, Y.homogeneous, label, n, np.array(res_m), np.array(res_deg), reproj, X0)
