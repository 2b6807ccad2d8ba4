"""RGB-D devices (``camera.device``); :func:`make_device` builds the configured one.

* ``realsense``: ``pyrealsense2`` (PyPI), colour + depth streams, depth aligned to colour
  with ``rs.align``, intrinsics and depth scale from the device, stamps from the frame's
  (global / system) timestamp (``realsense``);
* ``opencv``: an OpenCV depth capture (``cv2.CAP_OPENNI2`` for OpenNI cameras,
  ``cv2.CAP_OBSENSOR`` for Orbbec), depth already registered to colour, intrinsics from
  the config (or, for Orbbec, from the device) (``opencv_depth``);
* ``recording``: a directory written by :func:`~.sequence.write_sequence` (or by hand):
  ``sequence.json`` + colour PNGs + 16-bit depth PNGs, played with its timing
  (``camera.realtime``) or as fast as asked for (tests, benchmarks) (``sequence``).
"""

from __future__ import annotations

import time
from typing import Any

from ...sources.base import Clock, SourceError
from .base import RgbdDevice

__all__ = ["RgbdDevice", "make_device"]


def make_device(camera: Any, *, clock: Clock = time.time_ns, realtime: bool | None = None,
                loop: bool | None = None) -> RgbdDevice:
    """The device a ``CameraConfig`` names (not started); :class:`SourceError` if it cannot be.

    ``realtime`` and ``loop``, when given, replace the config's for a recording.
    """
    if camera.device == "recording":
        from .sequence import SequenceDevice

        if not camera.recording_path:
            raise SourceError("camera.recording_path: camera.device 'recording' needs an RGB-D sequence directory")
        return SequenceDevice(camera.recording_path, loop=camera.loop if loop is None else loop,
                              realtime=camera.realtime if realtime is None else realtime, clock=clock)
    if camera.device == "realsense":
        from .realsense import RealSenseDevice

        return RealSenseDevice(camera.width, camera.height, camera.fps, camera.serial, clock=clock)
    if camera.device == "opencv":
        from .opencv_depth import OpenCVDepthDevice

        return OpenCVDepthDevice(camera.opencv_index, camera.opencv_api, camera.intrinsics, camera.depth_scale,
                                 clock=clock)
    raise SourceError(f"camera.device must be realsense, opencv or recording, got {camera.device!r}")
