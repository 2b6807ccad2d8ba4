"""``zed``: Stereolabs ZED 2i body tracking (the paper's perception), through ``pyzed.sl``.

The ZED SDK's Python API (``pyzed.sl``) comes with the Stereolabs installer and needs an
NVIDIA GPU; the PyPI package named ``pyzed`` is unrelated. Without the SDK the source
refuses to build with a message saying so. Defaults are the paper's settings: HD720 at
60 FPS, body format BODY_34, ``HUMAN_BODY_ACCURATE``, detection confidence threshold 52,
tracking and body fitting on (``zed`` section of the perception config).

Per grab (worker thread, the camera's pace)::

    grab -> retrieve_bodies(bodies, runtime)   (only when bodies.is_new)
    each body with tracking_state OK: keypoint (34, 3) m in the camera frame
        (COORDINATE_SYSTEM.IMAGE = OpenCV's optical frame, x right / y down / z forward,
        the frame the eye-on-base extrinsic is calibrated in), keypoint_confidence (34,)
        in [0, 100] (non-finite = invalid keypoint, skipped), id (kept as the track id)
    BODY_34 -> canonical keypoints (head 26, nose 27, neck 3, chest 2, pelvis 0, shoulders
        5/12, elbows 6/13, wrists 7/14, hands 8/15, hand tips 9/16, hips 18/22)
    -> base frame -> Kalman tracker (velocities, dropouts, latency) -> body-part spheres

Stamps: ``bodies.timestamp`` (the image's capture time, Unix epoch ns, the wall clock the
bus uses); an SVO file being played is re-stamped with the clock (its stamps are old).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.wire import DEFAULT_FRAME, BodyParts

from .base import Clock, FrameError, SourceError
from .camera import CameraSource

__all__ = ["BODY_34", "BODY_34_TO_CANONICAL", "ZedSource", "ZedSnapshot", "import_sl"]

#: ZED BODY_34 keypoint indices (sl.BODY_34_PARTS).
BODY_34: dict[str, int] = {
    "pelvis": 0, "naval_spine": 1, "chest_spine": 2, "neck": 3, "left_clavicle": 4, "left_shoulder": 5,
    "left_elbow": 6, "left_wrist": 7, "left_hand": 8, "left_handtip": 9, "left_thumb": 10, "right_clavicle": 11,
    "right_shoulder": 12, "right_elbow": 13, "right_wrist": 14, "right_hand": 15, "right_handtip": 16,
    "right_thumb": 17, "left_hip": 18, "left_knee": 19, "left_ankle": 20, "left_foot": 21, "right_hip": 22,
    "right_knee": 23, "right_ankle": 24, "right_foot": 25, "head": 26, "nose": 27, "left_eye": 28, "left_ear": 29,
    "right_eye": 30, "right_ear": 31, "left_heel": 32, "right_heel": 33,
}
#: Canonical keypoint -> BODY_34 index.
BODY_34_TO_CANONICAL: dict[str, int] = {
    "head": 26, "nose": 27, "neck": 3, "chest": 2, "pelvis": 0,
    "left_shoulder": 5, "right_shoulder": 12, "left_elbow": 6, "right_elbow": 13,
    "left_wrist": 7, "right_wrist": 14, "left_hand": 8, "right_hand": 15,
    "left_handtip": 9, "right_handtip": 16, "left_hip": 18, "right_hip": 22,
}

#: A capture stamp further than this from the host clock is replaced by the host clock.
MAX_CLOCK_SKEW_NS = 1_000_000_000

SDK_HINT = ("the ZED SDK's Python API (pyzed.sl) comes with the Stereolabs ZED SDK installer and needs an "
            "NVIDIA GPU (the PyPI package named 'pyzed' is unrelated); see docs/perception.md")


def import_sl() -> Any:
    """The real ``pyzed.sl`` module, or :class:`SourceError` saying how to get it."""
    try:
        import pyzed.sl as sl  # noqa: PLC0415 - the real SDK, on the GPU host only
    except ImportError as exc:
        raise SourceError(f"source 'zed' cannot start: {exc}; {SDK_HINT}") from exc
    return sl


def _enum(sl: Any, enum: str, value: str, option: str) -> Any:
    group = getattr(sl, enum, None)
    if group is None:
        raise SourceError(f"zed.{option}: this ZED SDK has no sl.{enum} (SDK 4.x or later is needed)")
    member = getattr(group, value, None)
    if member is None:
        raise SourceError(f"zed.{option}: sl.{enum} has no {value!r}")
    return member


@dataclass
class ZedSnapshot:
    """What one grab gave: capture stamp and the bodies (ids, keypoints, confidences)."""

    stamp_ns: int
    ids: list[int]
    keypoints: list[np.ndarray]  # (34, 3) each, camera frame, m
    confidences: list[np.ndarray]  # (34,) each, [0, 1]


class ZedSource(CameraSource):
    """ZED body tracking -> tracked body-part spheres in the base frame."""

    name = "zed"

    def __init__(self, cfg: Any, T_base_camera: np.ndarray, *, body_model=None, tracking_cfg=None, depth_cfg=None,
                 sl: Any = None, clock: Clock = time.time_ns, frame: str = DEFAULT_FRAME, threaded: bool = True) -> None:
        from ..body_model import load_body_model
        from ..deproject import DeprojectConfig
        from ..tracking import PeopleTracker, TrackingConfig

        super().__init__(clock, frame=frame, threaded=threaded)
        self.sl = sl if sl is not None else import_sl()
        self.cfg = cfg
        self.T = np.asarray(T_base_camera, dtype=np.float64)
        self.body_model = body_model or load_body_model()
        self.depth_cfg = depth_cfg or DeprojectConfig()
        self.tracker = PeopleTracker(self.body_model.keypoints, tracking_cfg or TrackingConfig())
        missing = [k for k in self.body_model.keypoints if k not in BODY_34_TO_CANONICAL]
        if missing:
            raise SourceError(f"zed: BODY_34 has no keypoint for {missing}")
        self._index = np.array([BODY_34_TO_CANONICAL[k] for k in self.body_model.keypoints])
        s = self.sl
        # Check every enum name now: a typo fails before the bus is opened.
        self._resolution = _enum(s, "RESOLUTION", cfg.resolution, "resolution")
        self._depth_mode = _enum(s, "DEPTH_MODE", cfg.depth_mode, "depth_mode")
        self._model = _enum(s, "BODY_TRACKING_MODEL", cfg.detection_model, "detection_model")
        self._format = _enum(s, "BODY_FORMAT", cfg.body_format, "body_format")
        if cfg.body_format != "BODY_34":
            raise SourceError(f"zed.body_format: only BODY_34 is mapped to the body model, got {cfg.body_format!r}")
        self.camera = None
        self.intrinsics = None
        self.bodies_seen = 0
        self.grabs = 0
        self.svo_finished = False
        self.restamped = 0

    @classmethod
    def from_config(cls, config: Any, *, clock: Clock = time.time_ns, sl: Any = None, threaded: bool = True) -> ZedSource:
        from ..body_model import load_body_model
        from ..calibration.extrinsic import load_extrinsic

        sl = sl if sl is not None else import_sl()  # the SDK first: without it nothing else matters
        T = load_extrinsic(config.extrinsic_path)
        body = load_body_model(config.body_model or None)
        return cls(config.zed, T, body_model=body, tracking_cfg=config.tracking, depth_cfg=config.depth, sl=sl,
                   clock=clock, frame=config.frame, threaded=threaded)

    # -- device -------------------------------------------------------------------------
    def _open(self) -> None:
        from ..deproject import Intrinsics

        sl, cfg = self.sl, self.cfg
        init = sl.InitParameters()
        init.camera_resolution = self._resolution
        init.camera_fps = int(cfg.fps)
        init.depth_mode = self._depth_mode
        init.coordinate_units = sl.UNIT.METER
        init.coordinate_system = sl.COORDINATE_SYSTEM.IMAGE
        if cfg.max_range_m > 0:
            init.depth_maximum_distance = float(cfg.max_range_m)
        if cfg.svo_path:
            init.set_from_svo_file(cfg.svo_path)
        elif cfg.serial_number:
            init.set_from_serial_number(int(cfg.serial_number))
        camera = sl.Camera()
        err = camera.open(init)
        if err != sl.ERROR_CODE.SUCCESS:
            raise SourceError(f"ZED camera {cfg.svo_path or cfg.serial_number or '(first found)'}: cannot open: {err}")
        try:
            pt = sl.PositionalTrackingParameters()
            pt.set_as_static = True  # the camera is fixed (eye-on-base); body tracking needs this module
            err = camera.enable_positional_tracking(pt)
            if err != sl.ERROR_CODE.SUCCESS:
                raise SourceError(f"ZED camera: cannot enable positional tracking: {err}")
            bp = sl.BodyTrackingParameters()
            bp.enable_tracking = bool(cfg.enable_tracking)
            bp.enable_body_fitting = bool(cfg.enable_body_fitting)
            bp.body_format = self._format
            bp.detection_model = self._model
            err = camera.enable_body_tracking(bp)
            if err != sl.ERROR_CODE.SUCCESS:
                raise SourceError(f"ZED camera: cannot enable body tracking: {err}")
        except BaseException:
            camera.close()
            raise
        self.runtime = sl.RuntimeParameters()
        self.runtime.measure3D_reference_frame = sl.REFERENCE_FRAME.CAMERA
        self.body_runtime = sl.BodyTrackingRuntimeParameters()
        self.body_runtime.detection_confidence_threshold = float(cfg.confidence_threshold)
        self.bodies = sl.Bodies()
        try:
            info = camera.get_camera_information()
            conf = getattr(info, "camera_configuration", info)
            left = conf.calibration_parameters.left_cam
            res = getattr(conf, "resolution", None) or left.image_size
            self.intrinsics = Intrinsics(float(left.fx), float(left.fy), float(left.cx), float(left.cy),
                                         int(res.width), int(res.height))
        except (AttributeError, ValueError):
            self.intrinsics = None  # isotropic measurement noise then
        self.camera = camera

    def _grab(self, timeout_s: float) -> ZedSnapshot | None:
        sl, cam = self.sl, self.camera
        err = cam.grab(self.runtime)
        self.grabs += 1
        if err != sl.ERROR_CODE.SUCCESS:
            if err == getattr(sl.ERROR_CODE, "END_OF_SVOFILE_REACHED", object()):
                self.svo_finished = True
                if self.cfg.svo_loop:
                    cam.set_svo_position(0)
                elif self.threaded:
                    time.sleep(min(timeout_s, 0.05))
                return None
            raise RuntimeError(f"ZED grab failed: {err}")
        err = cam.retrieve_bodies(self.bodies, self.body_runtime)
        if err != sl.ERROR_CODE.SUCCESS:
            raise RuntimeError(f"ZED retrieve_bodies failed: {err}")
        bodies = self.bodies
        if not getattr(bodies, "is_new", True):
            return None
        stamp = int(bodies.timestamp.get_nanoseconds()) if not self.cfg.svo_path else 0
        now = self.clock()
        if stamp <= 0 or abs(stamp - now) > MAX_CLOCK_SKEW_NS:
            # An SVO's old stamps, or a camera clock that disagrees with ours: a capture stamp
            # a second off would make every keypoint look stale (or fresh) downstream.
            if stamp > 0 and not self.cfg.svo_path:
                self.restamped += 1
            stamp = now
        ok = sl.OBJECT_TRACKING_STATE.OK
        ids, kps, confs = [], [], []
        for body in bodies.body_list:
            if body.tracking_state != ok:
                continue
            kp = np.array(body.keypoint, dtype=np.float64)
            if kp.shape != (34, 3):
                raise FrameError(f"ZED body {body.id}: keypoint has shape {kp.shape}, BODY_34 needs (34, 3)")
            c = np.array(body.keypoint_confidence, dtype=np.float64).reshape(-1)
            if c.shape != (34,):
                raise FrameError(f"ZED body {body.id}: keypoint_confidence has shape {c.shape}, expected (34,)")
            c = np.clip(np.where(np.isfinite(c), c, 0.0) / 100.0, 0.0, 1.0)
            ids.append(int(body.id))
            kps.append(kp)
            confs.append(c)
        return ZedSnapshot(stamp, ids, kps, confs)

    def _process(self, snap: ZedSnapshot) -> None:
        from ..deproject import measurement_covariance, transform_points
        from ..tracking import Detection

        R = self.T[:3, :3]
        dets = []
        for tid, kp, conf in zip(snap.ids, snap.keypoints, snap.confidences):
            pts_cam = kp[self._index].copy()
            c = conf[self._index]
            valid = np.isfinite(pts_cam).all(axis=1) & (c >= self.cfg.keypoint_min_confidence) & (c > 0)
            with np.errstate(invalid="ignore"):
                valid &= (pts_cam[:, 2] > 0) & (pts_cam[:, 2] < 40.0)
            pts_cam[~valid] = np.nan
            if self.intrinsics is not None:
                cov = R @ measurement_covariance(pts_cam, self.intrinsics, self.depth_cfg) @ R.T
            else:
                cov = None
            pts = transform_points(self.T, pts_cam)
            pts[~valid] = np.nan
            dets.append(Detection(pts, np.where(valid, c, 0.0), cov, source_id=tid if tid >= 0 else None))
        self.bodies_seen += len(dets)
        self.tracker.update(snap.stamp_ns, dets)
        self.last_capture_ns = snap.stamp_ns

    def _output(self, publish_ns: int) -> BodyParts:
        people = self.tracker.predict(publish_ns)
        return self.body_model.spheres(self.tracker.last_update_ns or publish_ns, people, frame=self.frame)

    def _close(self) -> None:
        cam, self.camera = self.camera, None
        if cam is not None:
            for name in ("disable_body_tracking", "disable_positional_tracking"):
                fn = getattr(cam, name, None)
                if fn is not None:
                    try:
                        fn()
                    except Exception:  # pragma: no cover - best effort on shutdown
                        pass
            cam.close()

    @property
    def fps(self) -> float:
        return float(self.cfg.fps)

    @property
    def detail(self) -> str:
        where = self.cfg.svo_path or (f"serial {self.cfg.serial_number}" if self.cfg.serial_number else "first camera")
        state = ", SVO finished" if self.svo_finished and not self.cfg.svo_loop else ""
        return (f"zed {where} {self.cfg.resolution}@{self.cfg.fps} {self.cfg.body_format}, "
                f"{len(self.tracker.tracks)} tracked, {self._counts()}{state}")
