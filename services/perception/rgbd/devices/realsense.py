"""The ``realsense`` device: an Intel RealSense camera through ``pyrealsense2``."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ...deproject import Intrinsics
from ...sources.base import Clock, FrameError, SourceError
from ..frame import RgbdFrame
from .base import RgbdDevice

__all__ = ["RealSenseDevice"]


class RealSenseDevice(RgbdDevice):
    """An Intel RealSense camera through ``pyrealsense2`` (``pip install pyrealsense2``).

    Colour (RGB8) and depth (Z16) at ``width`` x ``height`` / ``fps``, depth aligned to colour.
    ``rs`` may be given (tests); otherwise the real ``pyrealsense2`` is imported.
    """

    name = "realsense"

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30, serial: str = "", *, rs: Any = None,
                 clock: Clock = time.time_ns) -> None:
        if rs is None:
            try:
                import pyrealsense2 as rs  # noqa: PLC0415 - optional, real hardware only
            except ImportError as exc:
                raise SourceError(f"camera.device 'realsense' needs pyrealsense2 (pip install pyrealsense2): {exc}") from exc
        self.rs = rs
        self.width, self.height, self._fps, self.serial = int(width), int(height), int(fps), str(serial)
        self.clock = clock
        self.pipeline = None
        self.align = None
        self.depth_scale = 0.001
        self.intrinsics = None
        self._last_number = None

    def start(self) -> None:
        rs = self.rs
        try:
            pipeline = rs.pipeline()
            cfg = rs.config()
            if self.serial:
                cfg.enable_device(self.serial)
            cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self._fps)
            cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self._fps)
            profile = pipeline.start(cfg)
            self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
            intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        except RuntimeError as exc:
            raise SourceError(f"RealSense camera {self.serial or '(first found)'}: cannot start: {exc}") from exc
        self.intrinsics = Intrinsics(intr.fx, intr.fy, intr.ppx, intr.ppy, intr.width, intr.height)
        self.align = rs.align(rs.stream.color)
        self.pipeline = pipeline

    def read(self, timeout_s: float) -> RgbdFrame | None:
        if self.pipeline is None:
            raise SourceError("RealSense camera not started")
        rs = self.rs
        try:
            frames = self.pipeline.wait_for_frames(int(max(timeout_s, 0.001) * 1000))
        except RuntimeError:  # "Frame didn't arrive within N": the camera stalls
            return None
        aligned = self.align.process(frames)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
        if not depth or not color:
            raise FrameError("RealSense frame set without depth or colour")
        number = frames.get_frame_number()
        if number == self._last_number:
            return None
        self._last_number = number
        # global_time / system_time are host wall-clock milliseconds; the hardware clock is not.
        domain = frames.get_frame_timestamp_domain()
        hw = getattr(rs.timestamp_domain, "hardware_clock", None)
        stamp = int(frames.get_timestamp() * 1e6) if domain != hw else self.clock()
        now = self.clock()
        if abs(stamp - now) > 1_000_000_000:  # a device clock that disagrees with ours
            stamp = now
        d = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(self.depth_scale)
        c = np.array(np.asanyarray(color.get_data()), dtype=np.uint8, copy=True)
        return RgbdFrame(stamp, c, d, self.intrinsics)

    def close(self) -> None:
        pipeline, self.pipeline = self.pipeline, None
        if pipeline is not None:
            try:
                pipeline.stop()
            except RuntimeError:
                pass

    @property
    def fps(self) -> float:
        return float(self._fps)

    @property
    def detail(self) -> str:
        return f"realsense {self.serial or '(first found)'} {self.width}x{self.height}@{self._fps}"
