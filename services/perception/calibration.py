"""Eye-on-base (eye-to-hand) calibration: where the camera is in the robot base frame.

Arrangement: the camera is fixed; a ChArUco board is held by the robot (rigidly on the
flange). For every sample ``i`` the robot's flange pose ``A_i = T_base_flange`` comes from the
bridge's joint state through the FR3 forward kinematics (:func:`flange_pose`), the board pose
``B_i = T_camera_board`` from the camera image (:func:`detect_board`). The unknowns are
``X = T_base_camera`` (what perception needs) and ``Y = T_flange_board`` (a by-product)::

    A_i Y = X B_i        for every i

Solved in two steps (:func:`solve_eye_to_hand`):

1. OpenCV's hand-eye solver in the eye-to-hand arrangement: ``cv2.calibrateHandEye`` fed the
   *inverted* robot poses (base -> flange) and the board poses returns camera -> base
   (``method=`` Park-Martin by default, passed as a keyword). Needs OpenCV 4.x or >= 5.1
   (the 5.0.0.93 wheels lack ``calibrateHandEye``).
2. A joint Levenberg-Marquardt refinement of ``X`` and ``Y`` that minimises the reprojection
   error of every detected board corner through the chain ``K X^-1 A_i Y P_j`` (when the
   corners are known), or the 3D distance between the board points seen through the robot
   and through the camera (when only poses are). The reprojection form is the maximum
   likelihood estimate for pixel noise: PnP poses are much less certain along the viewing
   ray than across it, which the closed-form solvers ignore.

The result is written as an **extrinsic file** (YAML, :func:`save_extrinsic`) that the
``zed`` and ``rgbd`` sources load (:func:`load_extrinsic`); ``hcbf calibrate`` drives it all.
Frames: the camera frame is OpenCV's optical frame (x right, y down, z forward), the one
both sources deliver their 3D points in.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .deproject import Intrinsics
from .sources.base import SourceError

__all__ = [
    "BoardObservation",
    "BoardSpec",
    "CalibrationError",
    "HandEyeResult",
    "detect_board",
    "flange_pose",
    "load_extrinsic",
    "load_samples",
    "make_board",
    "pose_error",
    "render_board_view",
    "save_extrinsic",
    "solve_eye_to_hand",
    "synthetic_views",
]

EXTRINSIC_FORMAT = "hcbf-extrinsic-1"
SAMPLES_FORMAT = "hcbf-calibration-samples-1"
HAND_EYE_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")


class CalibrationError(ValueError):
    """Calibration cannot be computed (too few samples, no board found, degenerate motion)."""


# ------------------------------------------------------------------------------ SE(3) helpers


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=np.float64)
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3) + _skew(w)
    k = _skew(w / th)
    return np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * k @ k


def so3_log(R: np.ndarray) -> np.ndarray:
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    th = math.acos(c)
    if th < 1e-9:
        return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    if math.pi - th < 1e-6:  # near pi: from the symmetric part
        B = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        i = int(np.argmax(axis))
        axis = B[:, i] / max(axis[i], 1e-12)
        return th * axis / np.linalg.norm(axis)
    return th / (2 * math.sin(th)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def _perturb(T: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """``exp(xi) T`` with ``xi = [w, v]`` (left perturbation, rotation about T's origin... in base)."""
    return make_T(so3_exp(xi[:3]) @ T[:3, :3], T[:3, 3] + xi[3:])


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error in m, rotation error in degrees) between two poses."""
    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    dr = float(np.degrees(np.linalg.norm(so3_log(T_est[:3, :3] @ T_true[:3, :3].T))))
    return dt, dr


def _orthonormal(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.linalg.det(U @ Vt)])
    return U @ D @ Vt


# ------------------------------------------------------------------------------ board


@dataclass
class BoardSpec:
    """The ChArUco board (``calibration.board`` of ``hcbf calibrate``). Lengths in metres."""

    squares_x: int = 5
    squares_y: int = 7
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_5X5_100"

    def validate(self) -> None:
        if not (2 <= self.squares_x <= 50 and 2 <= self.squares_y <= 50):
            raise ValueError(f"squares must be in [2, 50], got {self.squares_x}x{self.squares_y}")
        if not (0 < self.marker_m < self.square_m):
            raise ValueError(f"need 0 < marker_m < square_m, got {self.marker_m}, {self.square_m}")
        import cv2

        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_100)")

    def as_dict(self) -> dict:
        return {"squares_x": self.squares_x, "squares_y": self.squares_y, "square_m": self.square_m,
                "marker_m": self.marker_m, "dictionary": self.dictionary}

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m


def make_board(spec: BoardSpec):
    """The ``cv2.aruco.CharucoBoard`` of ``spec``."""
    import cv2

    spec.validate()
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    return cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_m, spec.marker_m, dictionary)


def board_image(spec: BoardSpec, px_per_m: float = 4000.0) -> np.ndarray:
    """The board's printable image (grey, no margin): ``px_per_m`` pixels per metre."""
    w, h = spec.size_m
    return make_board(spec).generateImage((int(round(w * px_per_m)), int(round(h * px_per_m))), marginSize=0,
                                          borderBits=1)


@dataclass
class BoardObservation:
    """The board seen in one image: its pose and the corners it was computed from."""

    T_cam_board: np.ndarray
    ids: np.ndarray  # (N,) ChArUco corner ids
    corners_px: np.ndarray  # (N, 2) undistorted pixel positions
    object_points: np.ndarray  # (N, 3) the same corners in the board frame
    reprojection_px: float


def _camera_matrix(K: Intrinsics | np.ndarray) -> np.ndarray:
    return K.matrix if isinstance(K, Intrinsics) else np.asarray(K, dtype=np.float64).reshape(3, 3)


def detect_board(
    image: np.ndarray,
    spec: BoardSpec,
    K: Intrinsics | np.ndarray,
    dist: Sequence[float] | None = None,
    min_corners: int = 6,
    board=None,
) -> BoardObservation | None:
    """The board's pose in a (colour or grey) image, or ``None`` if too little of it is seen."""
    import cv2

    img = np.asarray(image)
    if img.size == 0:
        raise CalibrationError("empty image")
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    if gray.dtype != np.uint8:
        raise CalibrationError(f"image must be 8-bit, got {gray.dtype}")
    board = board if board is not None else make_board(spec)
    detector = cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < min_corners:
        return None
    obj, imgp = board.matchImagePoints(corners, ids)
    obj = obj.reshape(-1, 3).astype(np.float64)
    imgp = imgp.reshape(-1, 2).astype(np.float64)
    Km = _camera_matrix(K)
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64)
    if np.any(d):
        imgp = cv2.undistortPoints(imgp.reshape(-1, 1, 2), Km, d, P=Km).reshape(-1, 2)
    if board.checkCharucoCornersCollinear(ids):
        return None
    ok, rvec, tvec = cv2.solvePnP(obj, imgp, Km, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, imgp, Km, None, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, Km, None)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - imgp) ** 2, axis=1))))
    R, _ = cv2.Rodrigues(rvec)
    return BoardObservation(make_T(R, tvec.reshape(3)), ids.reshape(-1).astype(np.int64), imgp, obj, err)


# ------------------------------------------------------------------------------ robot


def flange_pose(q: Sequence[float], model=None) -> np.ndarray:
    """``T_base_flange`` (4x4) of the FR3 at joint angles ``q`` (the bridge's RobotState.q)."""
    import pinocchio as pin

    from shared.robot import dh

    model = model if model is not None else _fr3()
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (model.n,) or not np.isfinite(q).all():
        raise CalibrationError(f"q must be {model.n} finite joint angles, got {q.tolist()}")
    pin.framesForwardKinematics(model.model, model.data, q)
    return np.array(model.data.oMf[model.model.getFrameId(dh.FLANGE_FRAME)].homogeneous)


_FR3 = None


def _fr3():
    global _FR3
    if _FR3 is None:
        from shared.robot.model import RobotModel

        _FR3 = RobotModel(spheres=[])
    return _FR3


# ------------------------------------------------------------------------------ solver


@dataclass
class HandEyeResult:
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


def _average_pose(Ts: Sequence[np.ndarray]) -> np.ndarray:
    R = _orthonormal(sum(T[:3, :3] for T in Ts))
    t = np.mean([T[:3, 3] for T in Ts], axis=0)
    return make_T(R, t)


def _lm(residual, x0: np.ndarray, iterations: int = 30, eps: float = 1e-7) -> np.ndarray:
    """Levenberg-Marquardt on ``residual(x)`` with a forward-difference Jacobian."""
    x = x0.astype(np.float64).copy()
    r = residual(x)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(iterations):
        J = np.empty((r.size, x.size))
        for j in range(x.size):
            dx = np.zeros_like(x)
            dx[j] = eps
            J[:, j] = (residual(x + dx) - r) / eps
        g = J.T @ r
        H = J.T @ J
        improved = False
        for _ in range(10):
            step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
            r_new = residual(x + step)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                x, r, cost = x + step, r_new, c_new
                lam = max(lam / 10, 1e-12)
                improved = True
                break
            lam *= 10
        if not improved or np.linalg.norm(step) < 1e-12:
            break
    return x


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

    A = [np.asarray(T, dtype=np.float64) for T in T_base_flange]
    B = [np.asarray(T, dtype=np.float64) for T in T_cam_board]
    n = len(A)
    if n != len(B):
        raise CalibrationError(f"{n} robot poses but {len(B)} board poses")
    if n < 3:
        raise CalibrationError(f"need at least 3 samples (10-20 recommended), got {n}")
    if method not in HAND_EYE_METHODS:
        raise CalibrationError(f"unknown hand-eye method {method!r}; choose one of {', '.join(HAND_EYE_METHODS)}")
    rot_spread = max(pose_error(A[i], A[0])[1] for i in range(n))
    if rot_spread < 5.0:
        raise CalibrationError(
            f"the robot poses differ by at most {rot_spread:.1f} deg of rotation: tilt the board (rotate the "
            "flange about two different axes by 20-40 deg) between samples"
        )
    if not hasattr(cv2, "calibrateHandEye"):
        raise CalibrationError(f"OpenCV {cv2.__version__} has no calibrateHandEye (5.0.0.x wheels lack it; use 4.x or >= 5.1)")
    Ainv = [inv_T(T) for T in A]
    R_hand, t_hand = cv2.calibrateHandEye(
        R_gripper2base=[T[:3, :3] for T in Ainv],
        t_gripper2base=[T[:3, 3].reshape(3, 1) for T in Ainv],
        R_target2cam=[T[:3, :3] for T in B],
        t_target2cam=[T[:3, 3].reshape(3, 1) for T in B],
        method=getattr(cv2, f"CALIB_HAND_EYE_{method.upper()}"),
    )
    X = make_T(_orthonormal(np.asarray(R_hand)), np.asarray(t_hand).reshape(3))
    if not np.isfinite(X).all():
        raise CalibrationError("the hand-eye solver returned non-finite values (degenerate motion?)")
    X0 = X.copy()
    Y = _average_pose([Ainv[i] @ X @ B[i] for i in range(n)])
    label = method
    if refine:
        use_pixels = observations is not None and K is not None
        if use_pixels:
            if len(observations) != n:
                raise CalibrationError(f"{n} samples but {len(observations)} observations")
            Km = _camera_matrix(K)
            obj = [np.asarray(o.object_points, dtype=np.float64) for o in observations]
            pix = [np.asarray(o.corners_px, dtype=np.float64) for o in observations]

            def residual(xi: np.ndarray) -> np.ndarray:
                Xp, Yp = _perturb(X, xi[:6]), _perturb(Y, xi[6:])
                Xinv = inv_T(Xp)
                out = []
                for i in range(n):
                    C = Xinv @ A[i] @ Yp  # camera <- board
                    p = obj[i] @ C[:3, :3].T + C[:3, 3]
                    z = np.where(p[:, 2] > 1e-6, p[:, 2], 1e-6)
                    u = Km[0, 0] * p[:, 0] / z + Km[0, 2]
                    v = Km[1, 1] * p[:, 1] / z + Km[1, 2]
                    out.append(np.stack([u - pix[i][:, 0], v - pix[i][:, 1]], axis=1).ravel())
                return np.concatenate(out)

            label += "+reprojection"
        else:
            P = board_points if board_points is not None else np.array(
                [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]], dtype=np.float64
            )

            def residual(xi: np.ndarray) -> np.ndarray:
                Xp, Yp = _perturb(X, xi[:6]), _perturb(Y, xi[6:])
                out = []
                for i in range(n):
                    D = Xp @ B[i] - A[i] @ Yp
                    out.append((P @ D[:3, :3].T + D[:3, 3]).ravel())
                return np.concatenate(out)

            label += "+points"
        xi = _lm(residual, np.zeros(12))
        X, Y = _perturb(X, xi[:6]), _perturb(Y, xi[6:])
        X[:3, :3] = _orthonormal(X[:3, :3])
        Y[:3, :3] = _orthonormal(Y[:3, :3])
    res_m, res_deg = [], []
    for i in range(n):
        dt, dr = pose_error(X @ B[i], A[i] @ Y)
        res_m.append(dt)
        res_deg.append(dr)
    reproj = math.nan
    if observations is not None and K is not None:
        Km = _camera_matrix(K)
        errs = []
        for i, o in enumerate(observations):
            C = inv_T(X) @ A[i] @ Y
            p = o.object_points @ C[:3, :3].T + C[:3, 3]
            uv = (p[:, :2] / p[:, 2:3]) * [Km[0, 0], Km[1, 1]] + [Km[0, 2], Km[1, 2]]
            errs.append(np.sum((uv - o.corners_px) ** 2, axis=1))
        reproj = float(np.sqrt(np.mean(np.concatenate(errs))))
    return HandEyeResult(X, Y, label, n, np.array(res_m), np.array(res_deg), reproj, X0)


# ------------------------------------------------------------------------------ extrinsic file


def save_extrinsic(path: str | Path, T_base_camera: np.ndarray, **meta) -> Path:
    """Write the extrinsic file (atomically); ``meta`` goes along (method, residuals...)."""
    T = np.asarray(T_base_camera, dtype=np.float64)
    _check_transform(T, str(path))
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": EXTRINSIC_FORMAT,
        "description": "camera (OpenCV optical frame: x right, y down, z forward) -> robot base; p_base = T p_cam",
        "T_base_camera": [[float(v) for v in row] for row in T],
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in meta.items()},
    }
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text("# written by `hcbf calibrate`; loaded by the zed and rgbd perception sources\n"
                   + yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    tmp.replace(p)
    return p


def _check_transform(T: np.ndarray, where: str) -> np.ndarray:
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise SourceError(f"extrinsic {where}: T_base_camera must be a finite 4x4 matrix")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise SourceError(f"extrinsic {where}: the last row of T_base_camera must be [0, 0, 0, 1]")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
        raise SourceError(f"extrinsic {where}: the rotation part of T_base_camera is not a rotation matrix")
    if np.linalg.norm(T[:3, 3]) > 20.0:
        raise SourceError(f"extrinsic {where}: the camera is {np.linalg.norm(T[:3, 3]):.1f} m from the base: not metres?")
    return T


def load_extrinsic(path: str | Path) -> np.ndarray:
    """``T_base_camera`` from an extrinsic file; :class:`SourceError` saying what is wrong."""
    p = Path(path)
    if not str(path):
        raise SourceError("extrinsic_path is empty: the camera sources need the camera-to-base transform "
                          "(run `hcbf calibrate`, see docs/perception.md)")
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SourceError(
            f"extrinsic file {str(p)!r} not found: run `hcbf calibrate` to create it (docs/perception.md) "
            "or point extrinsic_path at an existing one"
        ) from None
    except OSError as exc:
        raise SourceError(f"extrinsic file {str(p)!r}: cannot read: {exc.strerror or exc}") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SourceError(f"extrinsic file {str(p)!r} is not valid YAML: {exc}") from None
    if not isinstance(doc, dict) or "T_base_camera" not in doc:
        raise SourceError(f"extrinsic file {str(p)!r} has no T_base_camera (a 4x4 matrix)")
    try:
        T = np.array(doc["T_base_camera"], dtype=np.float64)
    except (TypeError, ValueError):
        raise SourceError(f"extrinsic file {str(p)!r}: T_base_camera must be a 4x4 matrix of numbers") from None
    T = _check_transform(T, repr(str(p)))
    T[:3, :3] = _orthonormal(T[:3, :3])
    return T


# ------------------------------------------------------------------------------ samples on disk


def load_samples(directory: str | Path) -> tuple[dict, list[dict]]:
    """``(meta, samples)`` of a capture directory (``samples.json``, written by capture).

    ``samples.json``: ``{"format": "hcbf-calibration-samples-1", "intrinsics": {fx, fy, cx, cy,
    width, height}, "distortion": [k1, k2, p1, p2, k3], "board": {BoardSpec fields},
    "samples": [{"image": "000.png", "q": [7 joint angles]} | {"image": ..., "T_base_flange":
    4x4}, ...]}``.
    """
    d = Path(directory)
    f = d / "samples.json" if d.is_dir() else d
    try:
        doc = json.loads(f.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"no samples file {str(f)!r} (capture samples first: hcbf calibrate capture)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"samples file {str(f)!r}: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("samples"), list):
        raise CalibrationError(f"samples file {str(f)!r}: needs a 'samples' list")
    return doc, doc["samples"]


# ------------------------------------------------------------------------------ synthetic data


def look_at_board(rng: np.random.Generator, spec: BoardSpec, distance: tuple[float, float] = (0.6, 1.1),
                  tilt_deg: float = 35.0, lateral_m: float = 0.15) -> np.ndarray:
    """A random ``T_cam_board``: the board in front of the camera, facing it, tilted."""
    ax, ay = np.radians(rng.uniform(-tilt_deg, tilt_deg, size=2))
    roll = np.radians(rng.uniform(-30, 30))
    R = so3_exp([0, 0, roll]) @ so3_exp([ax, 0, 0]) @ so3_exp([0, ay, 0])
    w, h = spec.size_m
    centre = np.array([rng.uniform(-lateral_m, lateral_m), rng.uniform(-lateral_m, lateral_m), rng.uniform(*distance)])
    return make_T(R, centre - R @ np.array([w / 2, h / 2, 0.0]))


def synthetic_views(
    rng: np.random.Generator,
    n: int,
    T_base_camera: np.ndarray,
    T_flange_board: np.ndarray,
    K: Intrinsics,
    spec: BoardSpec,
    *,
    pixel_noise: float = 0.3,
    robot_noise_m: float = 1e-4,
    robot_noise_deg: float = 0.01,
) -> tuple[list[np.ndarray], list[np.ndarray], list[BoardObservation], list[np.ndarray]]:
    """Synthetic samples with known ground truth: ``(A_meas, B_meas, observations, B_true)``.

    Board poses in front of the camera; robot poses ``A = X B Y^-1`` (then perturbed by the
    robot's repeatability); board corners projected, perturbed by ``pixel_noise`` (px std)
    and turned into measured board poses by PnP, as the detector would.
    """
    import cv2

    board = make_board(spec)
    obj_all = np.asarray(board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
    Km = K.matrix
    A_meas, B_meas, obs, B_true = [], [], [], []
    while len(A_meas) < n:
        B = look_at_board(rng, spec)
        p = obj_all @ B[:3, :3].T + B[:3, 3]
        uv = p[:, :2] / p[:, 2:3] * [K.fx, K.fy] + [K.cx, K.cy]
        inside = (uv[:, 0] > 5) & (uv[:, 0] < K.width - 5) & (uv[:, 1] > 5) & (uv[:, 1] < K.height - 5)
        if inside.sum() < 8:
            continue
        uvn = uv[inside] + rng.normal(0.0, pixel_noise, size=(inside.sum(), 2))
        obj = obj_all[inside]
        ok, rvec, tvec = cv2.solvePnP(obj, uvn, Km, None, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        rvec, tvec = cv2.solvePnPRefineLM(obj, uvn, Km, None, rvec, tvec)
        Rm, _ = cv2.Rodrigues(rvec)
        Bm = make_T(Rm, tvec.reshape(3))
        A = T_base_camera @ B @ inv_T(T_flange_board)
        noise = make_T(so3_exp(np.radians(rng.normal(0, robot_noise_deg, 3))), rng.normal(0, robot_noise_m, 3))
        A_meas.append(A @ noise)
        B_meas.append(Bm)
        B_true.append(B)
        obs.append(BoardObservation(Bm, np.flatnonzero(inside), uvn, obj, 0.0))
    return A_meas, B_meas, obs, B_true


def render_board_view(
    spec: BoardSpec,
    K: Intrinsics,
    T_cam_board: np.ndarray,
    rng: np.random.Generator | None = None,
    *,
    noise_std: float = 2.0,
    blur_sigma: float = 0.6,
    supersample: int = 2,
    texture: np.ndarray | None = None,
) -> np.ndarray:
    """A grey camera image (K.height x K.width) of the board at ``T_cam_board``.

    The board texture is mapped with the plane homography ``K [r1 r2 t]``, rendered at
    ``supersample`` times the resolution and averaged down (anti-aliasing), on a mid-grey
    background, slightly blurred (optics), with Gaussian sensor noise.
    """
    import cv2

    rng = rng or np.random.default_rng(0)
    px_per_m = 4000.0
    tex = texture if texture is not None else board_image(spec, px_per_m)
    s = supersample
    Ks = np.array([[K.fx * s, 0, (K.cx + 0.5) * s - 0.5], [0, K.fy * s, (K.cy + 0.5) * s - 0.5], [0, 0, 1]])
    # board texture pixel (a, b) <-> board point ((a + 0.5) / ppm, (b + 0.5) / ppm, 0)
    S = np.array([[1 / px_per_m, 0, 0.5 / px_per_m], [0, 1 / px_per_m, 0.5 / px_per_m], [0, 0, 1]])
    H = Ks @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]]) @ S
    size = (K.width * s, K.height * s)
    canvas = cv2.warpPerspective(tex, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=128)
    mask = cv2.warpPerspective(np.full(tex.shape, 255, np.uint8), H, size, flags=cv2.INTER_NEAREST, borderValue=0)
    bg = np.full(canvas.shape, 128, np.uint8)
    canvas = np.where(mask > 0, canvas, bg)
    img = cv2.resize(canvas, (K.width, K.height), interpolation=cv2.INTER_AREA).astype(np.float32)
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
    img += rng.normal(0.0, noise_std, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------ capture / solve


def _spec_from(doc: dict) -> BoardSpec:
    b = doc.get("board") or {}
    try:
        spec = BoardSpec(**b)
        spec.validate()
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"samples: bad board description {b!r}: {exc}") from None
    return spec


def solve_samples(directory: str | Path, *, method: str = "park", model=None) -> tuple[HandEyeResult, dict]:
    """Detect the board in every captured image and solve; ``(result, report)``.

    Samples whose board is not found (or too few corners) are skipped and listed in the
    report; robot poses come from ``q`` through :func:`flange_pose` (or ``T_base_flange``).
    """
    import cv2

    doc, samples = load_samples(directory)
    root = Path(directory) if Path(directory).is_dir() else Path(directory).parent
    try:
        K = Intrinsics.from_dict(doc.get("intrinsics") or {})
    except ValueError as exc:
        raise CalibrationError(f"samples: {exc}") from None
    dist = doc.get("distortion") or None
    spec = _spec_from(doc)
    board = make_board(spec)
    A, B, obs, used, skipped = [], [], [], [], []
    for i, s in enumerate(samples):
        name = s.get("image", f"#{i}")
        img = cv2.imread(str(root / name), cv2.IMREAD_GRAYSCALE) if "image" in s else None
        if img is None:
            skipped.append({"sample": i, "image": name, "why": "image missing or unreadable"})
            continue
        o = detect_board(img, spec, K, dist, board=board)
        if o is None:
            skipped.append({"sample": i, "image": name, "why": "board not found (or too few corners)"})
            continue
        if "T_base_flange" in s:
            Ai = np.array(s["T_base_flange"], dtype=np.float64)
            if Ai.shape != (4, 4) or not np.isfinite(Ai).all():
                raise CalibrationError(f"sample {i}: T_base_flange must be a finite 4x4 matrix")
        elif "q" in s:
            Ai = flange_pose(s["q"], model)
        else:
            raise CalibrationError(f"sample {i}: needs q (joint angles) or T_base_flange")
        A.append(Ai)
        B.append(o.T_cam_board)
        obs.append(o)
        used.append(i)
    if len(A) < 3:
        raise CalibrationError(f"only {len(A)} of {len(samples)} samples show the board; need at least 3 "
                               f"(skipped: {skipped})")
    result = solve_eye_to_hand(A, B, method=method, observations=obs, K=K)
    report = {
        "samples": len(samples),
        "used": used,
        "skipped": skipped,
        "method": result.method,
        "reprojection_px_rms": result.reprojection_px,
        "residual_mm_rms": result.rms_m * 1e3,
        "residual_deg_rms": result.rms_deg,
        "residual_mm": (result.residual_m * 1e3).round(3).tolist(),
        "T_base_camera": result.T_base_camera.tolist(),
        "T_flange_board": result.T_flange_board.tolist(),
    }
    return result, report


def capture_samples(
    grab,
    robot_q,
    directory: str | Path,
    K: Intrinsics,
    spec: BoardSpec,
    *,
    count: int,
    trigger=None,
    distortion: Sequence[float] | None = None,
    min_rotation_deg: float = 8.0,
    log=print,
) -> int:
    """Capture ``count`` samples: image (``grab() -> RGB or grey``) + joints (``robot_q()``).

    ``trigger()`` decides when to take one (e.g. the user pressed Enter; ``None``: whenever
    the board is seen and the flange rotated at least ``min_rotation_deg`` from every sample
    so far). Writes the images and ``samples.json`` (:func:`load_samples`); returns how many.
    """
    import cv2

    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    samples: list[dict] = []
    poses: list[np.ndarray] = []
    board = make_board(spec)

    def write() -> None:
        doc = {"format": SAMPLES_FORMAT, "intrinsics": K.as_dict(), "distortion": list(distortion or []),
               "board": spec.as_dict(), "samples": samples}
        (root / "samples.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")

    attempts = 0
    while len(samples) < count:
        attempts += 1
        if trigger is not None and not trigger():
            break
        img = grab()
        q = robot_q()
        if img is None or q is None:
            log(f"calibrate: no {'image' if img is None else 'robot state'} yet")
            if attempts > 50 * count:
                break
            continue
        q = np.asarray(q, dtype=np.float64)
        A = flange_pose(q)
        if trigger is None and any(pose_error(A, P)[1] < min_rotation_deg for P in poses):
            if attempts > 50 * count:
                break
            continue
        o = detect_board(img, spec, K, distortion, board=board)
        if o is None:
            log("calibrate: board not found in this image; move it into view")
            if attempts > 50 * count:
                break
            continue
        name = f"{len(samples):03d}.png"
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        cv2.imwrite(str(root / name), gray)
        samples.append({"image": name, "q": q.tolist(), "corners": int(len(o.ids))})
        poses.append(A)
        write()
        log(f"calibrate: sample {len(samples)}/{count}: {len(o.ids)} corners, reprojection {o.reprojection_px:.2f} px")
    write()
    return len(samples)
