"""The ChArUco board: its description, its printable image, and its pose in a camera image."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..deproject import Intrinsics
from . import CalibrationError

__all__ = ["BoardObservation", "BoardSpec", "board_image", "camera_matrix", "detect_board", "make_board"]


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


def camera_matrix(K: Intrinsics | np.ndarray) -> np.ndarray:
    """The 3x3 pinhole matrix of ``K`` (Intrinsics or already a matrix)."""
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
    Km = camera_matrix(K)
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
    T = pin.SE3(R, tvec.reshape(3)).homogeneous
    return BoardObservation(T, ids.reshape(-1).astype(np.int64), imgp, obj, err)
