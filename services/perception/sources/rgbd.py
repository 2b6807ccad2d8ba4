"""``rgbd``: an RGB-D camera + a 2D pose model on the CPU -> tracked body-part spheres.

The device, the frame check and the per-frame pipeline are in ``services.perception.rgbd``
(its package doc shows the stages); this module runs them as a :class:`CameraSource`
(threading and error counting in ``sources.camera``).
"""

from __future__ import annotations

import time
from typing import Any

from shared.wire import DEFAULT_FRAME, BodyParts

from ..rgbd.devices import RgbdDevice, make_device
from ..rgbd.frame import RgbdFrame
from ..rgbd.pipeline import RgbdPipeline
from .base import Clock, SourceError
from .camera import CameraSource

__all__ = ["RgbdSource"]


class RgbdSource(CameraSource):
    """RGB-D camera + pose model -> tracked body-part spheres in the base frame."""

    name = "rgbd"

    def __init__(self, device: RgbdDevice, pipeline: RgbdPipeline, *, clock: Clock = time.time_ns,
                 frame: str = DEFAULT_FRAME, threaded: bool = True, grab_timeout_s: float = 0.5) -> None:
        super().__init__(clock, frame=frame, threaded=threaded, grab_timeout_s=grab_timeout_s)
        self.device = device
        self.pipeline = pipeline
        self.last_times: dict[str, float] = {}

    @classmethod
    def from_config(cls, config: Any, *, clock: Clock = time.time_ns, pose_model=None, device: RgbdDevice | None = None,
                    threaded: bool = True) -> RgbdSource:
        """Build from a PerceptionConfig (checks everything before any device is opened)."""
        from ..body_model import load_body_model
        from ..calibration.extrinsic import load_extrinsic
        from ..pose import PoseModelUnavailable, make_pose_model

        T = load_extrinsic(config.extrinsic_path)
        body = load_body_model(config.body_model or None)
        cam = config.camera
        if device is None:
            device = make_device(cam, clock=clock)
        if pose_model is None:
            try:
                pc = config.pose
                pose_model = make_pose_model(pc.model, min_detection_confidence=pc.min_detection_confidence,
                                             min_tracking_confidence=pc.min_tracking_confidence,
                                             smooth_landmarks=pc.smooth_landmarks)
            except PoseModelUnavailable as exc:
                raise SourceError(f"source 'rgbd': {exc}") from exc
        pipeline = RgbdPipeline(pose_model, T, depth_cfg=config.depth, tracking_cfg=config.tracking, body_model=body)
        return cls(device, pipeline, clock=clock, frame=config.frame, threaded=threaded, grab_timeout_s=cam.timeout_s)

    def _open(self) -> None:
        self.device.start()

    def _grab(self, timeout_s: float) -> RgbdFrame | None:
        return self.device.read(timeout_s)

    def _process(self, frame: RgbdFrame) -> None:
        times = self.pipeline.process(frame)
        self.last_times = times.ms
        self.last_capture_ns = frame.stamp_ns

    def _output(self, publish_ns: int) -> BodyParts:
        return self.pipeline.frame(publish_ns, frame=self.frame)

    def _close(self) -> None:
        self.device.close()
        try:
            self.pipeline.pose.close()
        except Exception:  # pragma: no cover - closing is best effort
            pass

    @property
    def fps(self) -> float:
        return self.device.fps

    @property
    def detail(self) -> str:
        people = len(self.pipeline.tracker.tracks)
        return f"rgbd {self.device.detail}, pose {self.pipeline.pose.name}, {people} tracked, {self._counts()}"
