"""The extrinsic file: ``T_base_camera`` as YAML, written by ``hcbf calibrate``, read by the sources."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from ..sources.base import SourceError

__all__ = ["EXTRINSIC_FORMAT", "load_extrinsic", "save_extrinsic"]

EXTRINSIC_FORMAT = "hcbf-extrinsic-1"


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
    T[:3, :3] = Rotation.from_matrix(T[:3, :3]).as_matrix()  # the nearest rotation
    return T
