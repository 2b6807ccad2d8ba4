"""Synthetic calibration data with a known ground truth (tests, ``hcbf calibrate synthetic``)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..deproject import Intrinsics
from .board import BoardObservation, BoardSpec, board_image, make_board

__all__ = ["look_at_board", "render_board_view", "synthetic_views"]


def look_at_board(rng: np.random.Generator, spec: BoardSpec, distance: tuple[float, float] = (0.6, 1.1),
                  tilt_deg: float = 35.0, lateral_m: float = 0.15) -> np.ndarray:
    """A random ``T_cam_board``: the board in front of the camera, facing it, tilted."""
    ax, ay = np.radians(rng.uniform(-tilt_deg, tilt_deg, size=2))
    roll = np.radians(rng.uniform(-30, 30))
    R = pin.exp3(np.array([0.0, 0.0, roll])) @ pin.exp3(np.array([ax, 0.0, 0.0])) @ pin.exp3(np.array([0.0, ay, 0.0]))
    w, h = spec.size_m
    centre = np.array([rng.uniform(-lateral_m, lateral_m), rng.uniform(-lateral_m, lateral_m), rng.uniform(*distance)])
    return pin.SE3(R, centre - R @ np.array([w / 2, h / 2, 0.0])).homogeneous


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
    X = pin.SE3(np.asarray(T_base_camera, dtype=np.float64))
    Y_inv = pin.SE3(np.asarray(T_flange_board, dtype=np.float64)).inverse()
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
        Bm = pin.SE3(Rm, tvec.reshape(3)).homogeneous
        A = X * pin.SE3(B) * Y_inv
        noise = pin.SE3(pin.exp3(np.radians(rng.normal(0, robot_noise_deg, 3))), rng.normal(0, robot_noise_m, 3))
        A_meas.append((A * noise).homogeneous)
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
