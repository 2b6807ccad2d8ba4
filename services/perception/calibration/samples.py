"""A sample directory: capture (image + joint angles per sample) and solve it.

``samples.json`` + one grey PNG per sample (format in :func:`load_samples`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..deproject import Intrinsics
from . import CalibrationError
from .board import BoardSpec, detect_board, make_board
from .flange import flange_pose
from .hand_eye import HandEyeResult, pose_error, solve_eye_to_hand

__all__ = ["SAMPLES_FORMAT", "capture_samples", "load_samples", "solve_samples"]

SAMPLES_FORMAT = "hcbf-calibration-samples-1"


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
