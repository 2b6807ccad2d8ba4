"""Configuration of the perception service (``hcbf perception --print-config`` shows it)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from shared.config import BusConfig, ConfigError
from shared.config_fields import bounded
from services.scenario import BUILTIN

from .deproject import DeprojectConfig
from .sources import PLANNED, SOURCES
from .tracking import TrackingConfig

__all__ = ["CameraConfig", "PerceptionConfig", "PoseConfig", "ZedConfig"]

#: Default location of the eye-on-base extrinsic (written by ``hcbf calibrate``).
DEFAULT_EXTRINSIC = "calibration/camera_to_base.yaml"


@dataclass
class CameraConfig:
    """``camera``: the RGB-D device of the ``rgbd`` source (docs/perception.md)."""

    #: "realsense" (pyrealsense2), "opencv" (OpenNI2 / Orbbec capture) or "recording".
    device: str = bounded("realsense", choices=("realsense", "opencv", "recording"))
    #: recording: an RGB-D sequence directory (services.perception.rgbd.devices.sequence.write_sequence).
    recording_path: str = ""
    #: recording: start over at the end (else the camera "stops" and perception goes stale).
    loop: bool = False
    #: recording: play with the recorded timing (false: as fast as frames are asked for).
    realtime: bool = True
    #: realsense: stream size and rate (colour and depth), and the camera's serial ("" = first).
    width: int = bounded(640, ge=16, le=4096, unit="px")
    height: int = bounded(480, ge=16, le=4096, unit="px")
    fps: int = bounded(30, ge=1, le=240)
    serial: str = ""
    #: opencv: device index and capture API ("openni2" or "obsensor").
    opencv_index: int = 0
    opencv_api: str = bounded("openni2", choices=("openni2", "obsensor"))
    #: opencv: [fx, fy, cx, cy] of the colour image (Orbbec: empty = from the device).
    intrinsics: list[float] = field(default_factory=list)
    #: opencv: metres per depth unit.
    depth_scale: float = bounded(0.001, gt=0.0, unit="m")
    #: How long the capture thread waits for a frame before looking again, s.
    timeout_s: float = bounded(0.5, gt=0.0, le=10.0, unit="s")

    def validate(self) -> None:
        if self.intrinsics and (len(self.intrinsics) != 4 or not all(math.isfinite(v) for v in self.intrinsics)
                                or min(self.intrinsics[:2]) <= 0):
            raise ConfigError("intrinsics", f"must be empty or [fx, fy, cx, cy] with fx, fy > 0, got {self.intrinsics}")
        if self.device == "recording" and self.recording_path and not Path(self.recording_path).exists():
            raise ConfigError("recording_path", f"no such RGB-D sequence: {self.recording_path!r}")


@dataclass
class ZedConfig:
    """``zed``: ZED SDK settings of the ``zed`` source; defaults are the paper's."""

    resolution: str = "HD720"  # sl.RESOLUTION
    fps: int = bounded(60, ge=1, le=120)
    depth_mode: str = "NEURAL"  # sl.DEPTH_MODE
    detection_model: str = "HUMAN_BODY_ACCURATE"  # sl.BODY_TRACKING_MODEL
    body_format: str = "BODY_34"  # sl.BODY_FORMAT (only BODY_34 is mapped)
    #: sl.BodyTrackingRuntimeParameters.detection_confidence_threshold (0-100).
    confidence_threshold: float = bounded(52.0, ge=1.0, le=99.0)
    enable_tracking: bool = True
    enable_body_fitting: bool = True
    #: Keypoints whose ZED confidence (scaled to [0, 1]) is below this are ignored.
    keypoint_min_confidence: float = bounded(0.0, ge=0.0, le=1.0)
    #: 0 = the first camera found.
    serial_number: int = bounded(0, ge=0, note="(0 = the first camera)")
    #: Play an SVO recording instead of a live camera ("" = live).
    svo_path: str = ""
    svo_loop: bool = False
    #: InitParameters.depth_maximum_distance, m (0 = SDK default).
    max_range_m: float = bounded(0.0, ge=0.0, le=40.0, unit="m", note="(0 = the SDK's default)")

    def validate(self) -> None:
        if self.body_format != "BODY_34":
            raise ConfigError("body_format", f"only BODY_34 is mapped to the body model, got {self.body_format!r}")
        if self.svo_path and not Path(self.svo_path).is_file():
            raise ConfigError("svo_path", f"no such SVO file: {self.svo_path!r}")


@dataclass
class PoseConfig:
    """``pose``: the 2D pose model of the ``rgbd`` source (optional extra ``pose``)."""

    model: str = bounded("mediapipe", choices=("mediapipe",))
    min_detection_confidence: float = bounded(0.5, ge=0.0, le=1.0)
    min_tracking_confidence: float = bounded(0.5, ge=0.0, le=1.0)
    #: MediaPipe's own landmark smoothing (off: the Kalman tracker filters, and models the lag).
    smooth_landmarks: bool = False


@dataclass
class PerceptionConfig:
    """Settings of ``services.perception``; see docs/config.md for how they are loaded."""

    bus: BusConfig = field(default_factory=BusConfig)
    #: Cycle rate: how often the source is polled and BodyParts published (the paper's ZED 2i
    #: runs at 60 FPS). A replay plays frames no faster than this.
    rate_hz: float = bounded(60.0, gt=0.0, le=1000.0, unit="Hz")
    #: Where body parts come from: "sim", "replay", "zed" (ZED body tracking) or "rgbd"
    #: (RGB-D camera + CPU pose model).
    source: str = "sim"
    #: sim: a built-in scenario (easy, medium, hard) or a scenario file.
    scenario: str = "hard"
    #: sim: seed of the built-in scenario's start positions.
    seed: int = bounded(0, ge=0)
    #: replay: a bus recording (shared.recording) or a .jsonl body-parts file.
    replay_path: str = ""
    #: replay: playback speed factor (2.0 = twice as fast).
    replay_speed: float = bounded(1.0, gt=0.0)
    #: replay: start over at the end instead of going stale.
    replay_loop: bool = False
    #: How often PerceptionStatus is published.
    status_hz: float = bounded(1.0, gt=0.0, unit="Hz")
    #: Frame the published positions are expressed in (sources deliver the robot base frame).
    frame: str = "base"
    #: zed / rgbd: the eye-on-base extrinsic file (camera -> base), written by `hcbf calibrate`.
    extrinsic_path: str = DEFAULT_EXTRINSIC
    #: zed / rgbd: body model YAML mapping keypoints to spheres ("" = the built-in default,
    #: services/perception/body_model.yaml).
    body_model: str = ""
    camera: CameraConfig = field(default_factory=CameraConfig)
    zed: ZedConfig = field(default_factory=ZedConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    depth: DeprojectConfig = field(default_factory=DeprojectConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def validate(self) -> None:
        if self.status_hz > self.rate_hz:
            raise ConfigError("status_hz", f"must be <= rate_hz = {self.rate_hz:g} Hz, got {self.status_hz}")
        if self.source in PLANNED:
            raise ConfigError("source", f"{self.source!r} is not implemented yet; choose one of {', '.join(SOURCES)}")
        if self.source not in SOURCES:
            raise ConfigError("source", f"must be one of {', '.join(SOURCES)}, got {self.source!r}")
        if self.source == "sim":
            if self.scenario not in BUILTIN and not Path(self.scenario).is_file():
                raise ConfigError(
                    "scenario", f"must be a built-in ({', '.join(BUILTIN)}) or a scenario file, got {self.scenario!r}"
                )
        if self.source == "replay":
            if not self.replay_path:
                raise ConfigError("replay_path", "source 'replay' needs a recording or .jsonl file to play")
            if not Path(self.replay_path).is_file():
                raise ConfigError("replay_path", f"no such file: {self.replay_path!r}")
        if not 1 <= len(self.frame) <= 64:
            raise ConfigError("frame", f"must be 1-64 characters, got {self.frame!r}")
        if self.source in ("zed", "rgbd") and not self.extrinsic_path:
            raise ConfigError("extrinsic_path", f"source {self.source!r} needs the camera-to-base extrinsic file "
                              "(hcbf calibrate writes it)")
        if self.body_model and not Path(self.body_model).is_file():
            raise ConfigError("body_model", f"no such body model file: {self.body_model!r}")
        if self.source == "rgbd" and self.camera.device == "recording" and not self.camera.recording_path:
            raise ConfigError("camera.recording_path", "camera.device 'recording' needs an RGB-D sequence directory")
