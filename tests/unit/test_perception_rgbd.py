"""The ``rgbd`` source: devices, recorded sequences, corrupt frames, a camera that stops,
missing extrinsic / pose extra, and the service never publishing a non-finite position.

The pose model is scripted here (known pixels), so these tests need no MediaPipe; the real
model runs in test_perception_pose.py.
"""

from __future__ import annotations

import json
import types
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from services.perception.calibration.extrinsic import save_extrinsic
from services.perception.config import PerceptionConfig
from services.perception.deproject import Intrinsics
from services.perception.pose import BLAZEPOSE_NAMES, Pose2D, PoseModel
from services.perception.service import PerceptionService
from services.perception.rgbd.devices.opencv_depth import OpenCVDepthDevice
from services.perception.rgbd.devices.realsense import RealSenseDevice
from services.perception.rgbd.devices.sequence import SequenceDevice, write_sequence
from services.perception.rgbd.frame import RgbdFrame, check_frame
from services.perception.rgbd.pipeline import RgbdPipeline
from services.perception.sources import FrameError, SourceError, make_source
from services.perception.sources.rgbd import RgbdSource
from shared.config import ConfigError, load_config
from shared.wire import BodyParts, PerceptionStatus, decode

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "perception"
T0 = 1_700_000_000_000_000_000
K = Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
# optical frame -> base: camera 2 m in front of the robot, 1.2 m up, looking back at it
# (camera x = base +y, camera y = base -z, camera z = base -x)
T_BASE_CAM = pin.SE3(
    np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]), np.array([2.0, 0.0, 1.2])
).homogeneous

# pixel positions of a person facing the camera (640x480)
PIXELS = {"nose": (320, 120), "left_ear": (340, 115), "right_ear": (300, 115), "left_shoulder": (380, 190),
          "right_shoulder": (260, 190), "left_elbow": (400, 260), "right_elbow": (240, 260), "left_wrist": (410, 320),
          "right_wrist": (230, 320), "left_pinky": (412, 340), "right_pinky": (228, 340), "left_index": (408, 345),
          "right_index": (232, 345), "left_hip": (350, 330), "right_hip": (290, 330)}


class ScriptedPose(PoseModel):
    """Returns the PIXELS (shifted by ``dx`` px per call), or nobody when ``present`` is False."""

    name = "scripted"
    names = BLAZEPOSE_NAMES

    def __init__(self, dx: float = 0.0):
        self.dx = dx
        self.calls = 0
        self.present = True

    def detect(self, rgb):
        self.calls += 1
        if not self.present:
            return []
        uv = np.zeros((33, 2))
        conf = np.zeros(33)
        for n, (u, v) in PIXELS.items():
            i = BLAZEPOSE_NAMES.index(n)
            uv[i] = (u + self.dx * self.calls, v)
            conf[i] = 0.95
        return [Pose2D(BLAZEPOSE_NAMES, uv, conf)]


def scene_depth(z_person=1.5, z_wall=3.0):
    d = np.full((480, 640), z_wall, np.float32)
    d[90:360, 220:420] = z_person
    return d


def frame(i=0, depth=None, color=None, K_=K):
    rgb = np.full((480, 640, 3), 100, np.uint8) if color is None else color
    return RgbdFrame(T0 + i * 33_333_333, rgb, scene_depth() if depth is None else depth, K_)


class ListDevice:
    """An RgbdDevice from a list; then it stops (None for ever)."""

    name = "list"
    fps = 30.0
    detail = "list device"

    def __init__(self, frames):
        self.frames = list(frames)
        self.started = self.closed = False

    def start(self):
        self.started = True

    def read(self, timeout_s):
        item = self.frames.pop(0) if self.frames else None
        if isinstance(item, Exception):
            raise item
        return item

    def close(self):
        self.closed = True


def source(frames, pose=None, clock=None):
    pipe = RgbdPipeline(pose or ScriptedPose(), T_BASE_CAM)
    src = RgbdSource(ListDevice(frames), pipe, clock=clock or (lambda: T0 + 10_000_000), threaded=False)
    src.start()
    return src


# ------------------------------------------------------------------------------ pipeline


def test_scripted_person_lands_in_the_base_frame():
    src = source([frame(0)])
    f = src.read(0, None)
    assert f is not None and f.k > 0
    nose_cam = np.array([(320 - K.cx) * 1.5 / K.fx, (120 - K.cy) * 1.5 / K.fy, 1.5])
    nose_base = T_BASE_CAM[:3, :3] @ nose_cam + T_BASE_CAM[:3, 3]
    i = f.keypoint_names.index("nose")
    np.testing.assert_allclose(f.keypoints[i], nose_base, atol=1e-6)
    assert f.keypoints[i][0] == pytest.approx(0.5)  # 1.5 m in front of a camera 2 m out
    head = f.positions[f.names.index("head")]
    assert head[2] > f.positions[f.names.index("torso_2")][2]  # head above the pelvis
    assert set(f.names) >= {"head", "neck", "torso_0", "left_hand_0", "right_forearm_1"}
    assert f.header.stamp_ns == T0 and np.isfinite(f.positions).all()


def test_wrist_on_the_wall_is_dropped_by_the_bone_check():
    d = scene_depth()
    d[300:360, 400:420] = 3.0  # the left hand/wrist patch sees only the wall
    src = source([frame(0, depth=d)])
    f = src.read(0, None)
    assert "left_wrist" not in f.keypoint_names and "left_hand" not in f.keypoint_names
    for n in f.names:
        assert np.linalg.norm(f.positions[f.names.index(n)] - [0.5, 0.0, 1.0]) < 1.5


def test_motion_gives_velocity():
    pose = ScriptedPose(dx=2.0)  # 2 px per frame at 1.5 m, 500 px focal: 0.18 m/s
    wide = scene_depth()
    wide[90:360, 120:560] = 1.5  # the person stays in front of the same depth while moving
    frames = [frame(i, depth=wide) for i in range(40)]
    clock_t = {"v": T0}

    def clock():
        return clock_t["v"]

    src = source(frames, pose, clock)
    for i in range(40):
        clock_t["v"] = T0 + i * 33_333_333 + 1_000_000
        f = src.read(0, None)
    v = f.velocities[f.names.index("neck")]
    # image u -> camera x -> base +y (see T_BASE_CAM)
    assert v[1] > 0
    assert np.linalg.norm(v) == pytest.approx(2.0 * 30 * 1.5 / K.fx, rel=0.2)


# ------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "bad, match",
    [
        (frame(0, depth=np.zeros((240, 320), np.float32)), "not aligned"),
        (frame(0, color=np.zeros((0, 0, 3), np.uint8)), "empty"),
        (frame(0, color=np.zeros((480, 640), np.uint8)), "RGB uint8"),
        (frame(0, depth=np.zeros((480, 640), np.uint16)), "float"),
        (frame(0, K_=Intrinsics(500, 500, 160, 120, 320, 240)), "intrinsics"),
        (RgbdFrame(0, np.zeros((480, 640, 3), np.uint8), scene_depth(), K), "stamp"),
    ],
)
def test_corrupt_frames_are_frame_errors(bad, match):
    with pytest.raises(FrameError, match=match):
        check_frame(bad)


def test_corrupt_frames_nan_depth_and_a_camera_that_stops_never_publish_non_finite():
    nan_depth = np.full((480, 640), np.nan, np.float32)
    half_nan = scene_depth()
    half_nan[:, :320] = np.nan
    frames = [
        frame(0),
        frame(1, depth=np.zeros((10, 10), np.float32)),  # wrong size
        frame(2, color=np.zeros((0, 0, 3), np.uint8)),  # empty
        frame(3, depth=nan_depth),  # all NaN: every keypoint is a hole -> a dropout
        frame(4, depth=half_nan),
        RuntimeError("USB disconnected"),  # a device error
    ]
    src = source(frames)
    out = []
    errors = []
    for _ in range(9):
        try:
            out.append(src.read(0, None))
        except Exception as exc:  # what the service counts and logs
            errors.append(exc)
    frames_out = [f for f in out if f is not None]
    assert len(frames_out) == 3  # frames 0, 3 (predicted) and 4
    assert len(errors) == 3 and src.frame_errors == 2 and src.device_errors == 1
    for f in frames_out:
        assert np.isfinite(f.positions).all() and np.isfinite(f.velocities).all()
        assert np.isfinite(f.ages_s).all() and (f.ages_s >= 0).all()
    assert frames_out[1].ages_s.max() > 0  # frame 3 had no depth: predicted, aged
    assert out[-1] is None and out[-2] is None  # the camera stopped: nothing new
    assert "2 bad frames" in src.detail and "1 device errors" in src.detail


def test_service_goes_stale_when_the_camera_stops_and_publishes_only_finite(tmp_path):
    src = source([frame(i) for i in range(5)])
    cfg = PerceptionConfig(source="sim")
    svc = PerceptionService(cfg, source=src)
    parts, status = [], []
    svc._state_inbox = types.SimpleNamespace(poll=lambda: None)
    svc._parts_pub = types.SimpleNamespace(put=parts.append)
    svc._status_pub = types.SimpleNamespace(put=status.append)
    period = 16_666_667
    for i in range(20):
        svc.tick(i * period)
    assert len(parts) == 5
    for p in parts:
        assert np.isfinite(decode(p, BodyParts).positions).all()
    assert svc.stale(20 * period)
    st = decode(svc._status_pub and status[-1], PerceptionStatus) if status else None
    assert st is not None and st.source == "rgbd"


# ------------------------------------------------------------------------------ config / make_source


def write_extrinsic(tmp_path):
    return save_extrinsic(tmp_path / "camera_to_base.yaml", T_BASE_CAM, method="test")


def test_make_source_builds_an_rgbd_source_from_a_recording(tmp_path, monkeypatch):
    ext = write_extrinsic(tmp_path)
    seq = write_sequence(tmp_path / "seq", [(i / 30, np.full((480, 640, 3), 90, np.uint8), scene_depth()) for i in range(3)], K)
    import services.perception.pose as pose_pkg

    monkeypatch.setattr(pose_pkg, "make_pose_model", lambda kind, **kw: ScriptedPose())
    cfg = load_config(PerceptionConfig, overrides=["source=rgbd", f"extrinsic_path={ext}", "camera.device=recording",
                                                   f"camera.recording_path={seq}", "camera.realtime=false"], env={})
    src = make_source(cfg)
    assert isinstance(src, RgbdSource) and isinstance(src.device, SequenceDevice)
    np.testing.assert_allclose(src.pipeline.T, T_BASE_CAM, atol=1e-12)
    src.threaded = False
    src.start()
    f = src.read(0, None)
    assert f is not None and f.k > 0
    src.close()


def test_missing_extrinsic_file_is_a_clear_error(tmp_path):
    cfg = load_config(PerceptionConfig, overrides=["source=rgbd", f"extrinsic_path={tmp_path / 'nope.yaml'}"], env={})
    with pytest.raises(SourceError, match=r"extrinsic file .*nope.yaml' not found: run `hcbf calibrate`"):
        make_source(cfg)


def test_bad_extrinsic_files(tmp_path):
    from services.perception.calibration.extrinsic import load_extrinsic

    p = tmp_path / "e.yaml"
    for text, match in [("T_base_camera: [[1, 0], [0, 1]]", "4x4"), ("foo: 1", "no T_base_camera"),
                        ("T_base_camera: [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "not a rotation"),
                        ("T_base_camera: [[1,0,0,.nan],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "finite"), ("[", "YAML")]:
        p.write_text(text)
        with pytest.raises(SourceError, match=match):
            load_extrinsic(p)


def test_missing_pose_extra_names_the_extra(tmp_path, monkeypatch):
    import sys

    ext = write_extrinsic(tmp_path)
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # as if not installed
    cfg = load_config(PerceptionConfig, overrides=["source=rgbd", f"extrinsic_path={ext}", "camera.device=recording",
                                                   f"camera.recording_path={FIXTURES / 'tiny_rgbd'}"], env={})
    with pytest.raises(SourceError, match=r"\.\[pose\]"):
        make_source(cfg)


def test_config_checks_the_camera_options():
    with pytest.raises(ConfigError, match="camera.device"):
        load_config(PerceptionConfig, overrides=["camera.device=kinect"], env={})
    with pytest.raises(ConfigError, match="camera.recording_path"):
        load_config(PerceptionConfig, overrides=["source=rgbd", "camera.device=recording"], env={})
    with pytest.raises(ConfigError, match="camera.intrinsics"):
        load_config(PerceptionConfig, overrides=["camera.intrinsics=[1, 2]"], env={})
    with pytest.raises(ConfigError, match="tracking"):
        load_config(PerceptionConfig, overrides=["tracking.max_age_s=0"], env={})


# ------------------------------------------------------------------------------ devices


def test_committed_tiny_sequence_format(tmp_path):
    dev = SequenceDevice(FIXTURES / "tiny_rgbd", realtime=False, clock=lambda: T0)
    frames = [dev.read(0.0) for _ in range(4)]
    assert frames[-1] is None and dev.finished
    f = frames[1]
    assert f.color.shape == (48, 64, 3) and f.depth_m.dtype == np.float32
    assert f.depth_m[20, 30] == pytest.approx(1.25) and f.depth_m[0, 0] == 0.0
    assert tuple(f.color[0, 0]) == (40, 0, 0)  # RGB order survives the PNG round trip
    assert frames[2].stamp_ns - frames[0].stamp_ns == pytest.approx(2 / 30 * 1e9, abs=10)
    check_frame(f)


def test_sequence_round_trip_loop_and_realtime(tmp_path):
    d = scene_depth()
    d[0, 0] = np.nan
    seq = write_sequence(tmp_path / "s", [(0.0, np.zeros((480, 640, 3), np.uint8), d), (0.05, np.zeros((480, 640, 3), np.uint8), d)], K)
    dev = SequenceDevice(seq, loop=True, realtime=False, clock=lambda: T0)
    stamps = [dev.read(0.0).stamp_ns for _ in range(5)]
    assert np.all(np.diff(stamps) > 0)  # looping keeps time going forward
    dev = SequenceDevice(seq, realtime=True)
    assert dev.read(0.0) is not None and dev.read(0.0) is None  # the second one is not due yet
    assert dev.read(0.2) is not None
    got = dev.read(0.0)
    assert got is None and dev.finished
    assert np.isfinite(SequenceDevice(seq, realtime=False).read(0).depth_m).all()  # NaN -> 0 on disk


def test_bad_sequences(tmp_path):
    with pytest.raises(SourceError, match="no RGB-D sequence"):
        SequenceDevice(tmp_path / "none")
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "sequence.json").write_text(json.dumps({"frames": []}))
    with pytest.raises(SourceError, match="no frames"):
        SequenceDevice(tmp_path / "s")
    seq = write_sequence(tmp_path / "t", [(0.0, np.zeros((48, 64, 3), np.uint8), np.ones((48, 64)))],
                         Intrinsics(60, 60, 32, 24, 64, 48))
    (seq / "color" / "000000.png").write_bytes(b"not a png")
    with pytest.raises(FrameError, match="cannot read"):
        SequenceDevice(seq, realtime=False).read(0)


def fake_rs(width=640, height=480):
    """Just enough of pyrealsense2 for RealSenseDevice."""
    rs = types.SimpleNamespace()
    rs.stream = types.SimpleNamespace(depth="depth", color="color")
    rs.format = types.SimpleNamespace(z16="z16", rgb8="rgb8")
    rs.timestamp_domain = types.SimpleNamespace(hardware_clock="hw", system_time="sys", global_time="global")
    intr = types.SimpleNamespace(fx=610.0, fy=611.0, ppx=320.5, ppy=240.5, width=width, height=height)

    class Frame:
        def __init__(self, data):
            self.data = data

        def get_data(self):
            return self.data

        def __bool__(self):
            return True

    class FrameSet:
        def __init__(self, n):
            self.n = n

        def get_frame_number(self):
            return self.n

        def get_frame_timestamp_domain(self):
            return "global"

        def get_timestamp(self):
            return T0 / 1e6 + self.n * 33.3

    class Pipeline:
        def __init__(self):
            self.n = 0

        def start(self, cfg):
            self.cfg = cfg
            return types.SimpleNamespace(
                get_device=lambda: types.SimpleNamespace(first_depth_sensor=lambda: types.SimpleNamespace(get_depth_scale=lambda: 0.001)),
                get_stream=lambda s: types.SimpleNamespace(as_video_stream_profile=lambda: types.SimpleNamespace(get_intrinsics=lambda: intr)),
            )

        def wait_for_frames(self, timeout_ms):
            self.n += 1
            if self.n > 2:
                raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
            return FrameSet(self.n)

        def stop(self):
            self.stopped = True

    class Config:
        def __init__(self):
            self.streams = []

        def enable_stream(self, *a):
            self.streams.append(a)

        def enable_device(self, s):
            self.serial = s

    class Align:
        def __init__(self, to):
            self.to = to

        def process(self, fs):
            return types.SimpleNamespace(
                get_depth_frame=lambda: Frame(np.full((height, width), 1500, np.uint16)),
                get_color_frame=lambda: Frame(np.full((height, width, 3), 7, np.uint8)),
            )

    rs.pipeline, rs.config, rs.align = Pipeline, Config, Align
    return rs


def test_realsense_device_against_a_fake_pyrealsense2():
    dev = RealSenseDevice(rs=fake_rs(), clock=lambda: T0)
    dev.start()
    f = dev.read(1.0)
    assert f.intrinsics.fx == 610.0 and f.depth_m[0, 0] == pytest.approx(1.5) and f.color[0, 0, 0] == 7
    assert f.stamp_ns == pytest.approx(T0 + 33.3e6, abs=1e3)
    check_frame(f)
    assert dev.read(1.0) is not None and dev.read(0.1) is None  # a stalled camera: None, no exception
    dev.close()


def test_realsense_import_path_is_real():
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        with pytest.raises(SourceError, match="pip install pyrealsense2"):
            RealSenseDevice()
    else:  # pragma: no cover
        pass


def test_opencv_depth_device_against_a_fake_capture():
    import cv2

    class Cap:
        def __init__(self, index, api):
            self.index, self.api, self.props = index, api, {}

        def isOpened(self):
            return True

        def set(self, k, v):
            self.props[k] = v

        def grab(self):
            return True

        def retrieve(self, image, flag):
            if flag == cv2.CAP_OPENNI_DEPTH_MAP:
                return True, np.full((480, 640), 1200, np.uint16)
            return True, np.zeros((480, 640, 3), np.uint8)

        def release(self):
            pass

    fake = types.SimpleNamespace(**{k: getattr(cv2, k) for k in dir(cv2) if k.startswith(("CAP_", "COLOR_"))})
    fake.VideoCapture = Cap
    fake.cvtColor = cv2.cvtColor
    dev = OpenCVDepthDevice(0, "openni2", [500, 500, 319.5, 239.5], cv2_module=fake, clock=lambda: T0)
    dev.start()
    f = dev.read(1.0)
    assert f.depth_m[0, 0] == pytest.approx(1.2) and f.intrinsics.fx == 500
    check_frame(f)
    with pytest.raises(SourceError, match="intrinsics"):
        OpenCVDepthDevice(0, "openni2", [], cv2_module=fake)
