"""One RGB-D capture and the check that decides whether it can be used."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..sources.base import FrameError

__all__ = ["RgbdFrame", "check_frame"]


@dataclass
class RgbdFrame:
    """One capture: RGB ``uint8`` (H, W, 3), depth in metres (H, W; 0 or NaN = no depth)."""

    stamp_ns: int
    color: np.ndarray
    depth_m: np.ndarray
    intrinsics: Any  # deproject.Intrinsics of the colour image the depth is aligned to


def check_frame(frame: RgbdFrame) -> None:
    """Raise :class:`FrameError` unless the frame is usable.

    Refused: a missing, empty or wrongly typed image, depth not aligned to colour, intrinsics
    of another size, a bad stamp. NaN depth marks holes and is not an error.
    """
    c, d, K = frame.color, frame.depth_m, frame.intrinsics
    if c is None or d is None:
        raise FrameError("frame without colour or depth image")
    c, d = np.asarray(c), np.asarray(d)
    if c.size == 0 or d.size == 0:
        raise FrameError(f"empty image (colour {c.shape}, depth {d.shape})")
    if c.ndim != 3 or c.shape[2] != 3 or c.dtype != np.uint8:
        raise FrameError(f"colour must be RGB uint8 (H, W, 3), got {c.dtype} {c.shape}")
    if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
        raise FrameError(f"depth must be a float (H, W) image in metres, got {d.dtype} {d.shape}")
    if c.shape[:2] != d.shape:
        raise FrameError(f"depth {d.shape[1]}x{d.shape[0]} is not aligned to colour {c.shape[1]}x{c.shape[0]}")
    if K is None or (K.width, K.height) != (c.shape[1], c.shape[0]):
        size = "none" if K is None else f"{K.width}x{K.height}"
        raise FrameError(f"intrinsics ({size}) do not match the {c.shape[1]}x{c.shape[0]} image")
    if not isinstance(frame.stamp_ns, (int, np.integer)) or frame.stamp_ns <= 0:
        raise FrameError(f"bad capture stamp {frame.stamp_ns!r}")
