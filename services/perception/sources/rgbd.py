"""``rgbd``: a colour + aligned-depth camera and a 2D pose model on the CPU.

Pipeline per frame (:class:`RgbdPipeline`, timed per stage for ``hcbf bench perception``)::

    device      RgbdFrame: RGB uint8 (H, W, 3), depth in m (H, W; 0/NaN = none), intrinsics,
                capture stamp (wall clock)           RealSense | OpenCV device | recording
    check       wrong size, empty, mismatched depth / intrinsics -> FrameError (counted,
                nothing published for that frame); NaN depth = holes (not an error)
    pose        BlazePose (MediaPipe, optional extra ``pose``) -> 33 landmarks, pixels
    deproject   patch median / low percentile -> camera frame (services.perception.deproject),
                mapped to the canonical keypoints, implausible bones dropped,
                then -> base frame with the eye-on-base extrinsic (hcbf calibrate)
    track       constant-velocity Kalman per keypoint (services.perception.tracking)
    read()      keypoints predicted to the publish time -> body-part spheres (body_model)

Devices (``camera.device``):

* ``realsense``: ``pyrealsense2`` (PyPI), colour + depth streams, depth aligned to colour
  with ``rs.align``, intrinsics and depth scale from the device, stamps from the frame's
  (global / system) timestamp;
* ``opencv``: an OpenCV depth capture (``cv2.CAP_OPENNI2`` for OpenNI cameras,
  ``cv2.CAP_OBSENSOR`` for Orbbec), depth already registered to colour, intrinsics from
  the config (or, for Orbbec, from the device);
* ``recording``: a directory written by :func:`write_sequence` (or by hand): ``sequence.json``
  + colour PNGs + 16-bit depth PNGs, played with its timing (``camera.realtime``) or as fast
  as asked for (tests, benchmarks). Format in :func:`write_sequence`.

Threading: with ``threaded=True`` (the service) a worker thread grabs and processes frames
and :meth:`CameraSource.read` only hands over the newest result (the pose model takes ~30 ms,
longer than the 60 Hz service period); with ``threaded=False`` (tests, benchmarks) ``read``
grabs and processes one frame itself. A camera that stops delivering makes ``read`` return
``None`` (the service goes stale); device errors and bad frames are counted and raised from
``read`` once each (the service logs them), never published.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shared.wire import RobotState

from .base import BodyPartSource, BodyPartsFrame, Clock, SourceError

__all__ = [
    "CameraSource",
    "FrameError",
    "OpenCVDepthDevice",
    "RealSenseDevice",
    "RgbdDevice",
    "RgbdFrame",
    "RgbdPipeline",
    "RgbdSource",
    "SequenceDevice",
    "check_frame",
    "write_sequence",
]

log = logging.getLogger("hcbf.perception.rgbd")

SEQUENCE_FORMAT = "hcbf-rgbd-sequence-1"


class FrameError(ValueError):
    """A frame that cannot be used (wrong size, empty, mismatched depth...): skipped, counted."""


@dataclass
class RgbdFrame:
    """One capture: RGB ``uint8`` (H, W, 3), depth in metres (H, W; 0 or NaN = no depth)."""

    stamp_ns: int
    color: np.ndarray
    depth_m: np.ndarray
    intrinsics: Any  # deproject.Intrinsics of the colour image the depth is aligned to


def check_frame(frame: RgbdFrame) -> None:
    """Raise :class:`FrameError` unless the frame is usable (see the module doc)."""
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


# ------------------------------------------------------------------------------ devices


class RgbdDevice(ABC):
    """Where RGB-D frames come from. ``start()``, ``read(timeout_s)`` repeatedly, ``close()``."""

    name = "device"

    def start(self) -> None:  # noqa: B027 - optional hook
        """Open the device (raise :class:`SourceError` if it cannot be opened)."""

    @abstractmethod
    def read(self, timeout_s: float) -> RgbdFrame | None:
        """The next frame, waiting at most ``timeout_s``; ``None`` if none came in time."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device; idempotent."""

    @property
    def fps(self) -> float:
        return 0.0

    @property
    def detail(self) -> str:
        return self.name


def write_sequence(
    path: str | Path,
    frames: Iterable[tuple[float, np.ndarray, np.ndarray]],
    intrinsics: Any,
    depth_scale: float = 0.001,
    fps: float = 30.0,
) -> Path:
    """Write an RGB-D sequence directory: ``[(t_s, rgb uint8 (H,W,3), depth_m (H,W)), ...]``.

    Layout::

        sequence.json   {"format": "hcbf-rgbd-sequence-1", "intrinsics": {fx, fy, cx, cy,
                         width, height}, "depth_scale": 0.001, "fps": 30,
                         "frames": [{"t": 0.0, "color": "color/000000.png",
                                     "depth": "depth/000000.png"}, ...]}
        color/*.png     8-bit colour (PNG's usual RGB order)
        depth/*.png     16-bit depth, metres = value * depth_scale, 0 = no depth

    ``t`` is the capture time in seconds (non-decreasing). NaN / negative depths become 0.
    """
    import cv2

    root = Path(path)
    (root / "color").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (t, rgb, depth) in enumerate(frames):
        cname, dname = f"color/{i:06d}.png", f"depth/{i:06d}.png"
        if not cv2.imwrite(str(root / cname), cv2.cvtColor(np.asarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)):
            raise OSError(f"cannot write {root / cname}")
        d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        raw = np.clip(np.round(d / depth_scale), 0, 65535).astype(np.uint16)
        if not cv2.imwrite(str(root / dname), raw):
            raise OSError(f"cannot write {root / dname}")
        entries.append({"t": float(t), "color": cname, "depth": dname})
    doc = {"format": SEQUENCE_FORMAT, "intrinsics": intrinsics.as_dict(), "depth_scale": depth_scale, "fps": fps,
           "frames": entries}
    (root / "sequence.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return root


class SequenceDevice(RgbdDevice):
    """A recorded RGB-D sequence (:func:`write_sequence`) played back.

    ``realtime``: frame ``i`` is due ``t_i - t_0`` after the first read and stamped with the
    clock when delivered (like the ``replay`` source); otherwise each read returns the next
    frame at once, stamped ``start + (t_i - t_0)``. At the end: ``None`` for ever (the camera
    "stopped"), unless ``loop``.
    """

    name = "recording"

    def __init__(self, path: str | Path, *, loop: bool = False, realtime: bool = True,
                 clock: Clock = time.time_ns) -> None:
        from ..deproject import Intrinsics

        self.path = Path(path)
        f = self.path / "sequence.json" if self.path.is_dir() else self.path
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SourceError(f"camera.recording_path: no RGB-D sequence at {str(self.path)!r} "
                              "(a directory with sequence.json)") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise SourceError(f"camera.recording_path: cannot read {str(f)!r}: {exc}") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list) or not doc["frames"]:
            raise SourceError(f"camera.recording_path: {str(f)!r} has no frames")
        self.root = f.parent
        try:
            self.intrinsics = Intrinsics.from_dict(doc.get("intrinsics") or {})
        except ValueError as exc:
            raise SourceError(f"camera.recording_path: {str(f)!r}: {exc}") from None
        self.depth_scale = float(doc.get("depth_scale", 0.001))
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise SourceError(f"camera.recording_path: {str(f)!r}: depth_scale must be > 0")
        self.entries = doc["frames"]
        ts = []
        for i, e in enumerate(self.entries):
            if not isinstance(e, dict) or not {"t", "color", "depth"} <= set(e):
                raise SourceError(f"camera.recording_path: {str(f)!r} frames[{i}] needs t, color, depth")
            ts.append(float(e["t"]))
        self.t = np.array(ts) - ts[0]
        if np.any(np.diff(self.t) < 0):
            raise SourceError(f"camera.recording_path: {str(f)!r}: frame times must not decrease")
        self._fps = float(doc.get("fps", 0.0)) or ((len(ts) - 1) / self.t[-1] if self.t[-1] > 0 else 30.0)
        self.loop = loop
        self.realtime = realtime
        self.clock = clock
        self._next = 0
        self._base_ns: int | None = None
        self._period = float(self.t[-1]) + 1.0 / self._fps
        self.delivered = 0
        self.finished = False

    def _load(self, i: int, stamp_ns: int) -> RgbdFrame:
        import cv2

        e = self.entries[i]
        bgr = cv2.imread(str(self.root / e["color"]), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(self.root / e["depth"]), cv2.IMREAD_UNCHANGED)
        if bgr is None or raw is None:
            raise FrameError(f"frame {i}: cannot read {e['color'] if bgr is None else e['depth']}")
        if raw.ndim != 2:
            raise FrameError(f"frame {i}: depth image must be single-channel 16-bit, got shape {raw.shape}")
        depth = raw.astype(np.float32) * np.float32(self.depth_scale)
        return RgbdFrame(stamp_ns, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, self.intrinsics)

    def read(self, timeout_s: float) -> RgbdFrame | None:
        n = len(self.entries)
        if self._next >= n:
            if not self.loop:
                self.finished = True
                if timeout_s > 0:
                    time.sleep(min(timeout_s, 0.05))
                return None
            self._next = 0
            if self._base_ns is not None:
                self._base_ns += int(self._period * 1e9)
        i = self._next
        now = self.clock()
        if self._base_ns is None:
            self._base_ns = now
        due = self._base_ns + int(self.t[i] * 1e9)
        if self.realtime:
            wait = (due - now) / 1e9
            if wait > timeout_s:
                if timeout_s > 0:
                    time.sleep(timeout_s)
                return None
            if wait > 0:
                time.sleep(wait)
            stamp = self.clock()
        else:
            stamp = due
        self._next += 1
        self.delivered += 1
        return self._load(i, stamp)

    @property
    def fps(self) -> float:
        return self._fps

    @property
    def detail(self) -> str:
        state = "finished" if self.finished else f"frame {self._next}/{len(self.entries)}"
        return f"recording {self.path.name} ({self.intrinsics.width}x{self.intrinsics.height}, {state})"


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
        from ..deproject import Intrinsics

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
        from ..deproject import Intrinsics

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


# ------------------------------------------------------------------------------ pipeline


@dataclass
class StageTimes:
    """Wall time of each stage of one frame, ms."""

    ms: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.ms[stage] = (t1 - t0) * 1e3
        return t1


class RgbdPipeline:
    """Pose model + deprojection + tracking + body model for one camera (no threads)."""

    def __init__(self, pose_model, T_base_camera: np.ndarray, *, depth_cfg=None, tracking_cfg=None,
                 body_model=None) -> None:
        from ..body_model import KEYPOINTS, load_body_model
        from ..deproject import DeprojectConfig
        from ..pose import BLAZEPOSE_NAMES
        from ..tracking import PeopleTracker, TrackingConfig

        self.pose = pose_model
        self.T = np.asarray(T_base_camera, dtype=np.float64)
        self.depth_cfg = depth_cfg or DeprojectConfig()
        self.body_model = body_model or load_body_model()
        self.tracker = PeopleTracker(KEYPOINTS, tracking_cfg or TrackingConfig())
        self.landmarks = BLAZEPOSE_NAMES
        used = {"nose", "left_ear", "right_ear", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
                "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index", "left_hip",
                "right_hip"}
        self._used = np.array([n in used for n in BLAZEPOSE_NAMES])
        self.last_detections = 0
        self.last_valid_keypoints = 0

    def detections(self, frame: RgbdFrame, times: StageTimes | None = None):
        """Detections (base frame) of one checked frame; times the pose and deproject stages."""
        from ..deproject import deproject_keypoints, drop_implausible_bones, measurement_covariance, transform_points
        from ..pose import blazepose_to_canonical
        from ..tracking import Detection

        times = times or StageTimes()
        t0 = time.perf_counter()
        poses = self.pose.detect(frame.color)
        t0 = times.add("pose", t0)
        out = []
        R = self.T[:3, :3]
        for p in poses:
            conf = np.where(self._used, np.asarray(p.confidences, dtype=np.float64), 0.0)
            dep = deproject_keypoints(self.landmarks, p.uv, conf, frame.depth_m, frame.intrinsics, self.depth_cfg)
            pts_cam, kconf = blazepose_to_canonical(dep.points, dep.confidences, self.body_model.keypoints)
            drop_implausible_bones(self.body_model.keypoints, pts_cam, self.depth_cfg.max_bone_m)
            valid = np.isfinite(pts_cam).all(axis=1)
            cov = measurement_covariance(pts_cam, frame.intrinsics, self.depth_cfg)
            cov = R @ cov @ R.T
            pts = transform_points(self.T, pts_cam)
            pts[~valid] = np.nan
            out.append(Detection(pts, np.where(valid, kconf, 0.0), cov))
        times.add("deproject", t0)
        self.last_detections = len(out)
        self.last_valid_keypoints = int(sum(np.isfinite(d.points).all(axis=1).sum() for d in out))
        return out

    def process(self, frame: RgbdFrame) -> StageTimes:
        """Check, detect, deproject and track one frame (FrameError if it is unusable)."""
        times = StageTimes()
        check_frame(frame)
        dets = self.detections(frame, times)
        t0 = time.perf_counter()
        self.tracker.update(frame.stamp_ns, dets)
        times.add("tracking", t0)
        return times

    def frame(self, publish_ns: int) -> BodyPartsFrame:
        """Body-part spheres predicted to ``publish_ns``; stamped with the last capture time."""
        people = self.tracker.predict(publish_ns)
        stamp = self.tracker.last_update_ns or publish_ns
        return self.body_model.spheres(stamp, people)


# ------------------------------------------------------------------------------ sources


class CameraSource(BodyPartSource):
    """A camera-backed source: grab + process in a worker thread, ``read`` hands over results.

    Subclasses implement ``_open()``, ``_grab(timeout_s)`` (an item or ``None``),
    ``_process(item)`` (update the tracker; raise ``FrameError`` for a bad item),
    ``_output(publish_ns)`` (the frame) and ``_close()``.
    """

    def __init__(self, clock: Clock = time.time_ns, *, threaded: bool = True, grab_timeout_s: float = 0.5) -> None:
        super().__init__(clock)
        self.threaded = threaded
        self.grab_timeout_s = grab_timeout_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._new = False
        self._pending_error: BaseException | None = None
        self.frames_in = 0
        self.frames_processed = 0
        self.frame_errors = 0
        self.device_errors = 0
        self.last_error = ""
        self.last_capture_ns: int | None = None
        self._started = False
        self._fps_window: list[float] = []

    # -- subclass hooks ----------------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _grab(self, timeout_s: float) -> Any: ...

    @abstractmethod
    def _process(self, item: Any) -> None: ...

    @abstractmethod
    def _output(self, publish_ns: int) -> BodyPartsFrame: ...

    def _close(self) -> None:  # noqa: B027
        pass

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        if self._started:
            return
        self._open()
        self._started = True
        if self.threaded:
            self._stop.clear()
            self._thread = threading.Thread(target=self._worker, name=f"hcbf-{self.name}-camera", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
        if self._started:
            self._started = False
            self._close()

    def _step(self, timeout_s: float) -> bool:
        """Grab and process one item; True when the tracker got a new frame."""
        try:
            item = self._grab(timeout_s)
        except FrameError as exc:
            self._record(exc, frame=True)
            return False
        except Exception as exc:  # a device error: counted, the loop goes on
            self._record(exc, frame=False)
            if self.threaded:
                self._stop.wait(0.05)
            return False
        if item is None:
            return False
        self.frames_in += 1
        try:
            with self._lock:
                self._process(item)
                self._new = True
                self.frames_processed += 1
                now = time.monotonic()
                self._fps_window = [t for t in self._fps_window if now - t < 2.0] + [now]
        except FrameError as exc:
            self._record(exc, frame=True)
            return False
        except Exception as exc:
            self._record(exc, frame=True)
            return False
        return True

    def _record(self, exc: BaseException, frame: bool) -> None:
        with self._lock:
            if frame:
                self.frame_errors += 1
            else:
                self.device_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._pending_error = exc

    def _worker(self) -> None:
        while not self._stop.is_set():
            self._step(self.grab_timeout_s)

    def read(self, now_ns: int, robot_state: RobotState | None) -> BodyPartsFrame | None:
        if not self._started:
            raise SourceError(f"source {self.name!r} read before start()")
        if not self.threaded:
            self._step(0.0)
        with self._lock:
            if not self._new:
                err, self._pending_error = self._pending_error, None
                if err is not None:
                    raise err
                return None
            self._new = False
            self._pending_error = None
            return self._output(self.clock())

    @property
    def measured_fps(self) -> float:
        w = self._fps_window
        return (len(w) - 1) / (w[-1] - w[0]) if len(w) > 1 and w[-1] > w[0] else 0.0

    def _counts(self) -> str:
        parts = [f"{self.frames_processed} frames", f"{self.measured_fps:.1f} fps"]
        if self.frame_errors:
            parts.append(f"{self.frame_errors} bad frames")
        if self.device_errors:
            parts.append(f"{self.device_errors} device errors")
        if self.last_error and (self.frame_errors or self.device_errors):
            parts.append(f"last: {self.last_error[:200]}")
        return ", ".join(parts)


class RgbdSource(CameraSource):
    """RGB-D camera + pose model -> tracked body-part spheres in the base frame."""

    name = "rgbd"

    def __init__(self, device: RgbdDevice, pipeline: RgbdPipeline, *, clock: Clock = time.time_ns,
                 threaded: bool = True, grab_timeout_s: float = 0.5) -> None:
        super().__init__(clock, threaded=threaded, grab_timeout_s=grab_timeout_s)
        self.device = device
        self.pipeline = pipeline
        self.last_times: dict[str, float] = {}

    @classmethod
    def from_config(cls, config: Any, *, clock: Clock = time.time_ns, pose_model=None, device: RgbdDevice | None = None,
                    threaded: bool = True) -> RgbdSource:
        """Build from a PerceptionConfig (checks everything before any device is opened)."""
        from ..body_model import load_body_model
        from ..calibration import load_extrinsic
        from ..pose import PoseModelUnavailable, make_pose_model

        T = load_extrinsic(config.extrinsic_path)
        body = load_body_model(config.body_model or None)
        cam = config.camera
        if device is None:
            if cam.device == "recording":
                if not cam.recording_path:
                    raise SourceError("camera.recording_path: camera.device 'recording' needs an RGB-D sequence directory")
                device = SequenceDevice(cam.recording_path, loop=cam.loop, realtime=cam.realtime, clock=clock)
            elif cam.device == "realsense":
                device = RealSenseDevice(cam.width, cam.height, cam.fps, cam.serial, clock=clock)
            elif cam.device == "opencv":
                device = OpenCVDepthDevice(cam.opencv_index, cam.opencv_api, cam.intrinsics, cam.depth_scale, clock=clock)
            else:
                raise SourceError(f"camera.device must be realsense, opencv or recording, got {cam.device!r}")
        if pose_model is None:
            try:
                pc = config.pose
                pose_model = make_pose_model(pc.model, min_detection_confidence=pc.min_detection_confidence,
                                             min_tracking_confidence=pc.min_tracking_confidence,
                                             smooth_landmarks=pc.smooth_landmarks)
            except PoseModelUnavailable as exc:
                raise SourceError(f"source 'rgbd': {exc}") from exc
        pipeline = RgbdPipeline(pose_model, T, depth_cfg=config.depth, tracking_cfg=config.tracking, body_model=body)
        return cls(device, pipeline, clock=clock, threaded=threaded, grab_timeout_s=cam.timeout_s)

    def _open(self) -> None:
        self.device.start()

    def _grab(self, timeout_s: float) -> RgbdFrame | None:
        return self.device.read(timeout_s)

    def _process(self, frame: RgbdFrame) -> None:
        times = self.pipeline.process(frame)
        self.last_times = times.ms
        self.last_capture_ns = frame.stamp_ns

    def _output(self, publish_ns: int) -> BodyPartsFrame:
        return self.pipeline.frame(publish_ns)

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
