"""The ``opencv`` device: an OpenCV depth capture (OpenNI2 or Orbbec)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ...deproject import Intrinsics
from ...sources.base import Clock, FrameError, SourceError
from ..frame import RgbdFrame
from .base import RgbdDevice

__all__ = ["OpenCVDepthDevice"]


class OpenCVDepthDevice(RgbdDevice):
    """An OpenCV depth capture: OpenNI2 (``api='openni2'``) or Orbbec (``api='obsensor'``).

    Depth must be registered to colour (OpenNI2: ``CAP_PROP_OPENNI_REGISTRATION`` is switched
    on). Intrinsics: ``intrinsics=(fx, fy, cx, cy)`` from the config, or the Orbbec device's.
    ``cv2_module`` may be given (tests).
    """

    name = "opencv"

    def __init__(self, index: int = 0, api: str = "openni2", intrinsics: Sequence[float] = (), depth_scale: float = 0.001,
                 *, cv2_module: Any = None, clock: Clock = time.time_ns) -> None:
        import cv2 as _cv2

        self.cv2 = cv2_module or _cv2
        cv2 = self.cv2
        apis = {"openni2": "CAP_OPENNI2", "obsensor": "CAP_OBSENSOR"}
        if api not in apis:
            raise SourceError(f"camera.opencv_api must be one of {', '.join(apis)}, got {api!r}")
        if not hasattr(cv2, apis[api]):
            raise SourceError(f"this OpenCV build has no {apis[api]} (camera.opencv_api={api!r})")
        if api == "openni2" and len(intrinsics) != 4:
            raise SourceError("camera.intrinsics must be [fx, fy, cx, cy] for an OpenNI2 camera")
        self.index, self.api, self.depth_scale = int(index), api, float(depth_scale)
        self._intr = tuple(float(v) for v in intrinsics)
        self.clock = clock
        self.cap = None
        self.intrinsics = None

    def _flags(self) -> tuple[int, int]:
        cv2 = self.cv2
        if self.api == "openni2":
            return cv2.CAP_OPENNI_DEPTH_MAP, cv2.CAP_OPENNI_BGR_IMAGE
        return cv2.CAP_OBSENSOR_DEPTH_MAP, cv2.CAP_OBSENSOR_BGR_IMAGE

    def start(self) -> None:
        cv2 = self.cv2
        backend = cv2.CAP_OPENNI2 if self.api == "openni2" else cv2.CAP_OBSENSOR
        cap = cv2.VideoCapture(self.index, backend)
        if not cap.isOpened():
            raise SourceError(f"OpenCV depth camera {self.index} ({self.api}): cannot open")
        if self.api == "openni2" and hasattr(cv2, "CAP_PROP_OPENNI_REGISTRATION"):
            cap.set(cv2.CAP_PROP_OPENNI_REGISTRATION, 1)
        self.cap = cap

    def _intrinsics(self, w: int, h: int):
        if self._intr:
            fx, fy, cx, cy = self._intr
        else:
            cv2 = self.cv2
            fx, fy = self.cap.get(cv2.CAP_PROP_OBSENSOR_INTRINSIC_FX), self.cap.get(cv2.CAP_PROP_OBSENSOR_INTRINSIC_FY)
            cx, cy = self.cap.get(cv2.CAP_PROP_OBSENSOR_INTRINSIC_CX), self.cap.get(cv2.CAP_PROP_OBSENSOR_INTRINSIC_CY)
        return Intrinsics(fx, fy, cx, cy, w, h)

    def read(self, timeout_s: float) -> RgbdFrame | None:
        if self.cap is None:
            raise SourceError("OpenCV depth camera not started")
        if not self.cap.grab():
            return None
        stamp = self.clock()
        depth_flag, color_flag = self._flags()
        ok_d, depth = self.cap.retrieve(None, depth_flag)
        ok_c, bgr = self.cap.retrieve(None, color_flag)
        if not ok_d or not ok_c or depth is None or bgr is None:
            raise FrameError("OpenCV depth camera: grab gave no depth or colour")
        if bgr.ndim != 3 or depth.ndim != 2:
            raise FrameError(f"OpenCV depth camera: colour {bgr.shape}, depth {depth.shape}")
        if self.intrinsics is None or (self.intrinsics.width, self.intrinsics.height) != (bgr.shape[1], bgr.shape[0]):
            self.intrinsics = self._intrinsics(bgr.shape[1], bgr.shape[0])
        d = depth.astype(np.float32) * np.float32(self.depth_scale)
        return RgbdFrame(stamp, self.cv2.cvtColor(bgr, self.cv2.COLOR_BGR2RGB), d, self.intrinsics)

    def close(self) -> None:
        cap, self.cap = self.cap, None
        if cap is not None:
            cap.release()

    @property
    def detail(self) -> str:
        return f"opencv {self.api} device {self.index}"
