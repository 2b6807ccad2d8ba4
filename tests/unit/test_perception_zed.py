"""The ``zed`` source against a faithful fake of the ZED SDK's ``pyzed.sl`` (SDK 4.x API).

The fake mirrors what the source touches: ``sl.Camera`` (open / enable_positional_tracking /
enable_body_tracking / grab / retrieve_bodies / get_camera_information / close), the
parameter classes, the enums (ERROR_CODE, RESOLUTION, DEPTH_MODE, UNIT, COORDINATE_SYSTEM,
REFERENCE_FRAME, BODY_FORMAT, BODY_TRACKING_MODEL, OBJECT_TRACKING_STATE), ``sl.Bodies``
(``body_list``, ``timestamp.get_nanoseconds()``, ``is_new``) and ``sl.BodyData`` (``id``,
``tracking_state``, ``keypoint`` (34, 3), ``keypoint_confidence`` (34,) in 0-100, invalid
keypoints non-finite). The real ``import pyzed.sl`` path is exercised by
``test_real_sdk_import_path``.
"""

from __future__ import annotations

import enum
import types

import numpy as np
import pinocchio as pin
import pytest

from services.perception.calibration.extrinsic import save_extrinsic
from services.perception.config import PerceptionConfig, ZedConfig
from services.perception.service import PerceptionService
from services.perception.sources import SourceError, make_source
from services.perception.sources.zed import BODY_34, BODY_34_TO_CANONICAL, ZedSource, import_sl
from shared.config import load_config
from shared.wire import BodyParts, decode, encode

T0 = 1_700_000_000_000_000_000


def make_fake_sl(script):
    """A ``pyzed.sl`` look-alike; ``script`` is a list of grab results: a list of bodies
    (dicts: id, state, keypoint, confidence), an ERROR_CODE member, or "same" (is_new False)."""
    sl = types.ModuleType("pyzed.sl")

    class ERROR_CODE(enum.Enum):
        SUCCESS = 0
        FAILURE = 1
        CAMERA_NOT_DETECTED = 2
        END_OF_SVOFILE_REACHED = 3
        CAMERA_REBOOTING = 4

        def __str__(self):
            return self.name

    sl.ERROR_CODE = ERROR_CODE
    sl.RESOLUTION = enum.Enum("RESOLUTION", "HD2K HD1080 HD1200 HD720 SVGA VGA AUTO")
    sl.DEPTH_MODE = enum.Enum("DEPTH_MODE", "NONE PERFORMANCE QUALITY ULTRA NEURAL NEURAL_PLUS")
    sl.UNIT = enum.Enum("UNIT", "MILLIMETER CENTIMETER METER INCH FOOT")
    sl.COORDINATE_SYSTEM = enum.Enum("COORDINATE_SYSTEM", "IMAGE LEFT_HANDED_Y_UP RIGHT_HANDED_Y_UP RIGHT_HANDED_Z_UP")
    sl.REFERENCE_FRAME = enum.Enum("REFERENCE_FRAME", "WORLD CAMERA")
    sl.BODY_FORMAT = enum.Enum("BODY_FORMAT", "BODY_18 BODY_34 BODY_38")
    sl.BODY_TRACKING_MODEL = enum.Enum("BODY_TRACKING_MODEL", "HUMAN_BODY_FAST HUMAN_BODY_MEDIUM HUMAN_BODY_ACCURATE")
    sl.OBJECT_TRACKING_STATE = enum.Enum("OBJECT_TRACKING_STATE", "OFF OK SEARCHING TERMINATE")
    sl.BODY_34_PARTS = enum.IntEnum("BODY_34_PARTS", {k.upper(): v for k, v in BODY_34.items()})

    class _Params:
        def __init__(self, **kw):
            self.__dict__.update(kw)

    class InitParameters(_Params):
        def __init__(self):
            super().__init__(camera_resolution=sl.RESOLUTION.AUTO, camera_fps=0, depth_mode=sl.DEPTH_MODE.NEURAL,
                             coordinate_units=sl.UNIT.MILLIMETER, coordinate_system=sl.COORDINATE_SYSTEM.IMAGE,
                             depth_maximum_distance=-1, svo=None, serial=None)

        def set_from_svo_file(self, path):
            self.svo = path

        def set_from_serial_number(self, n):
            self.serial = n

    class PositionalTrackingParameters(_Params):
        def __init__(self):
            super().__init__(set_as_static=False)

    class BodyTrackingParameters(_Params):
        def __init__(self):
            super().__init__(enable_tracking=True, enable_body_fitting=False, body_format=sl.BODY_FORMAT.BODY_18,
                             detection_model=sl.BODY_TRACKING_MODEL.HUMAN_BODY_ACCURATE)

    class BodyTrackingRuntimeParameters(_Params):
        def __init__(self):
            super().__init__(detection_confidence_threshold=20.0)

    class RuntimeParameters(_Params):
        def __init__(self):
            super().__init__(measure3D_reference_frame=sl.REFERENCE_FRAME.WORLD)

    class Timestamp:
        def __init__(self, ns=0):
            self._ns = ns

        def get_nanoseconds(self):
            return self._ns

    class BodyData:
        def __init__(self):
            self.id = -1
            self.tracking_state = sl.OBJECT_TRACKING_STATE.OFF
            self.keypoint = np.full((34, 3), np.nan, np.float32)
            self.keypoint_confidence = np.full(34, np.nan, np.float32)
            self.confidence = 0.0

    class Bodies:
        def __init__(self):
            self.body_list = []
            self.timestamp = Timestamp()
            self.is_new = False
            self.is_tracked = False

    sl.InitParameters, sl.PositionalTrackingParameters = InitParameters, PositionalTrackingParameters
    sl.BodyTrackingParameters, sl.BodyTrackingRuntimeParameters = BodyTrackingParameters, BodyTrackingRuntimeParameters
    sl.RuntimeParameters, sl.Timestamp, sl.BodyData, sl.Bodies = RuntimeParameters, Timestamp, BodyData, Bodies

    cam_info = types.SimpleNamespace(camera_configuration=types.SimpleNamespace(
        resolution=types.SimpleNamespace(width=1280, height=720),
        calibration_parameters=types.SimpleNamespace(left_cam=types.SimpleNamespace(
            fx=700.0, fy=700.0, cx=640.0, cy=360.0, image_size=types.SimpleNamespace(width=1280, height=720)))))
    sl.opened = []

    class Camera:
        def __init__(self):
            self.is_open = False
            self.frame = 0
            self.calls = []
            sl.opened.append(self)

        def open(self, init):
            self.init = init
            if getattr(sl, "open_error", None):
                return sl.open_error
            self.is_open = True
            return ERROR_CODE.SUCCESS

        def enable_positional_tracking(self, p):
            self.pt = p
            return ERROR_CODE.SUCCESS

        def enable_body_tracking(self, p):
            self.bp = p
            return ERROR_CODE.SUCCESS

        def get_camera_information(self):
            return cam_info

        def grab(self, rt=None):
            assert self.is_open
            self.rt = rt
            if self.frame >= len(script):
                return ERROR_CODE.END_OF_SVOFILE_REACHED if self.init.svo else ERROR_CODE.CAMERA_NOT_DETECTED
            self.current = script[self.frame]
            self.frame += 1
            return self.current if isinstance(self.current, ERROR_CODE) else ERROR_CODE.SUCCESS

        def retrieve_bodies(self, bodies, brt=None):
            self.brt = brt
            if self.current == "same":
                bodies.is_new = False
                return ERROR_CODE.SUCCESS
            bodies.is_new = True
            bodies.timestamp = Timestamp(T0 + self.frame * 16_666_667)
            bodies.body_list = []
            for b in self.current:
                d = BodyData()
                d.id = b["id"]
                d.tracking_state = getattr(sl.OBJECT_TRACKING_STATE, b.get("state", "OK"))
                d.keypoint = np.asarray(b["keypoint"], np.float32)
                d.keypoint_confidence = np.asarray(b["confidence"], np.float32)
                bodies.body_list.append(d)
            return ERROR_CODE.SUCCESS

        def set_svo_position(self, n):
            self.frame = n

        def disable_body_tracking(self):
            self.calls.append("disable_body_tracking")

        def disable_positional_tracking(self):
            self.calls.append("disable_positional_tracking")

        def close(self):
            self.is_open = False
            self.calls.append("close")

    sl.Camera = Camera
    return sl


# A skeleton in the camera frame (IMAGE: x right, y down, z forward, m), 2 m in front.
def skeleton(dx=0.0, invalid=()):
    kp = np.full((34, 3), np.nan)
    pts = {"pelvis": (0, 0.1, 2), "naval_spine": (0, 0, 2), "chest_spine": (0, -0.15, 2), "neck": (0, -0.4, 2),
           "left_shoulder": (0.2, -0.38, 2), "right_shoulder": (-0.2, -0.38, 2), "left_elbow": (0.25, -0.1, 1.9),
           "right_elbow": (-0.25, -0.1, 1.9), "left_wrist": (0.2, 0.05, 1.65), "right_wrist": (-0.2, 0.05, 1.65),
           "left_hand": (0.2, 0.08, 1.58), "right_hand": (-0.2, 0.08, 1.58), "left_handtip": (0.2, 0.1, 1.5),
           "right_handtip": (-0.2, 0.1, 1.5), "left_hip": (0.12, 0.1, 2), "right_hip": (-0.12, 0.1, 2),
           "head": (0, -0.58, 2), "nose": (0, -0.56, 1.9)}
    for k, p in pts.items():
        kp[BODY_34[k]] = (p[0] + dx, p[1], p[2])
    conf = np.where(np.isfinite(kp[:, 0]), 80.0, np.nan)
    for k in invalid:
        kp[BODY_34[k]] = np.nan
        conf[BODY_34[k]] = np.nan
    return kp, conf


def body(id_, dx=0.0, state="OK", invalid=()):
    kp, conf = skeleton(dx, invalid)
    return {"id": id_, "state": state, "keypoint": kp, "confidence": conf}


# camera 2.5 m in front of the robot looking back at it: optical z -> base -x, x -> base y, y -> -z
# (camera x = base +y, camera y = base -z, camera z = base -x)
T_BASE_CAM = pin.SE3(
    np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]), np.array([2.5, 0.0, 1.2])
).homogeneous


def zed_source(script, **cfg):
    sl = make_fake_sl(script)

    def clock():  # the host clock: 5 ms after the latest capture
        return T0 + (sl.opened[0].frame if sl.opened else 0) * 16_666_667 + 5_000_000

    return ZedSource(ZedConfig(**cfg), T_BASE_CAM, sl=sl, clock=clock, threaded=False), sl


def test_body_34_indices_match_the_sdk():
    assert (BODY_34["pelvis"], BODY_34["neck"], BODY_34["head"], BODY_34["nose"]) == (0, 3, 26, 27)
    assert (BODY_34["left_shoulder"], BODY_34["right_shoulder"]) == (5, 12)
    assert (BODY_34["left_wrist"], BODY_34["right_wrist"], BODY_34["left_hand"], BODY_34["right_handtip"]) == (7, 14, 8, 16)
    assert [BODY_34[k] for k in ("left_eye", "left_ear", "right_eye", "right_ear")] == [28, 29, 30, 31]
    assert len(BODY_34) == 34 and sorted(BODY_34.values()) == list(range(34))
    assert set(BODY_34_TO_CANONICAL.values()) <= set(range(34))


def test_opens_the_camera_with_the_papers_settings():
    src, sl = zed_source([[body(3)]])
    src.start()
    cam = sl.opened[0]
    assert cam.init.camera_resolution == sl.RESOLUTION.HD720 and cam.init.camera_fps == 60
    assert cam.init.coordinate_units == sl.UNIT.METER and cam.init.coordinate_system == sl.COORDINATE_SYSTEM.IMAGE
    assert cam.pt.set_as_static
    assert cam.bp.body_format == sl.BODY_FORMAT.BODY_34 and cam.bp.enable_tracking and cam.bp.enable_body_fitting
    assert cam.bp.detection_model == sl.BODY_TRACKING_MODEL.HUMAN_BODY_ACCURATE
    src.read(0, None)
    assert cam.brt.detection_confidence_threshold == 52.0
    assert cam.rt.measure3D_reference_frame == sl.REFERENCE_FRAME.CAMERA
    src.close()
    assert cam.calls[-1] == "close" and "disable_body_tracking" in cam.calls


def test_keypoints_become_base_frame_spheres_with_track_ids_and_confidences():
    src, _ = zed_source([[body(3)]])
    src.start()
    f = src.read(0, None)
    assert f is not None and set(f.track_ids.tolist()) == {3}
    head = f.positions[f.names.index("head")]
    kp, _ = skeleton()
    expected = T_BASE_CAM[:3, :3] @ kp[BODY_34["head"]] + T_BASE_CAM[:3, 3]
    np.testing.assert_allclose(head, expected, atol=1e-6)
    assert head[2] > 1.7  # the head is up in the base frame
    assert np.allclose(f.confidences, 0.8, atol=0.01) and f.header.stamp_ns == T0 + 16_666_667  # 5 ms of decay
    assert f.priorities[f.names.index("head")] == 0
    decode(encode(f), BodyParts)


def test_non_finite_keypoints_are_skipped_never_published():
    src, _ = zed_source([[body(1, invalid=("left_wrist", "left_hand", "left_handtip", "head"))]])
    src.start()
    f = src.read(0, None)
    assert np.isfinite(f.positions).all() and np.isfinite(f.velocities).all()
    assert not any(n.startswith("left_hand") for n in f.names)
    i = f.names.index("head")  # head missing -> the nose fallback, still strict
    assert f.priorities[i] == 0 and f.radii[i] == pytest.approx(0.16)


def test_several_people_searching_bodies_and_velocity():
    script = [[body(4, dx=0.01 * i), body(9, dx=-1.0), body(5, state="SEARCHING")] for i in range(30)]
    src, _ = zed_source(script)
    src.start()
    for _ in range(30):
        f = src.read(0, None)
    assert sorted(set(f.track_ids.tolist())) == [4, 9]
    v = f.velocities[(f.track_ids == 4)]
    # camera x -> base y: 0.01 m per 16.7 ms frame = 0.6 m/s along base y
    assert np.median(v[:, 1]) == pytest.approx(0.6, abs=0.1)
    assert np.abs(f.velocities[f.track_ids == 9]).max() < 0.1


def test_no_new_bodies_then_end_of_svo_goes_stale(tmp_path):
    svo = tmp_path / "rec.svo2"
    svo.write_bytes(b"")
    src, sl = zed_source([[body(1)], "same"], svo_path=str(svo))
    src.start()
    assert src.read(0, None) is not None
    assert src.read(0, None) is None  # bodies.is_new False: nothing new
    assert src.read(0, None) is None and src.svo_finished  # end of file: the camera stopped
    assert "SVO finished" in src.detail


def test_a_camera_that_fails_raises_counts_and_publishes_nothing():
    src, sl = zed_source([[body(1)]])  # one frame, then CAMERA_NOT_DETECTED for ever
    src.start()
    assert src.read(0, None) is not None
    for n in (1, 2):
        with pytest.raises(RuntimeError, match="CAMERA_NOT_DETECTED"):
            src.read(0, None)
        assert src.device_errors == n
    assert "2 device errors" in src.detail


def test_a_camera_clock_far_from_ours_is_replaced():
    sl = make_fake_sl([[body(1)]])
    src = ZedSource(ZedConfig(), T_BASE_CAM, sl=sl, clock=lambda: T0 + 3600 * 10**9, threaded=False)
    src.start()
    f = src.read(0, None)
    assert f.header.stamp_ns == T0 + 3600 * 10**9 and src.restamped == 1 and f.k > 0


def test_open_failure_and_bad_enum_names_are_source_errors():
    sl = make_fake_sl([])
    sl.open_error = sl.ERROR_CODE.CAMERA_NOT_DETECTED
    src = ZedSource(ZedConfig(), T_BASE_CAM, sl=sl, threaded=False)
    with pytest.raises(SourceError, match="cannot open: CAMERA_NOT_DETECTED"):
        src.start()
    with pytest.raises(SourceError, match="zed.resolution"):
        ZedSource(ZedConfig(resolution="HD9000"), T_BASE_CAM, sl=make_fake_sl([]))


def test_threaded_source_hands_over_frames(tmp_path):
    import time

    script = [[body(2, dx=0.001 * i)] for i in range(200)]
    sl = make_fake_sl(script)
    src = ZedSource(ZedConfig(), T_BASE_CAM, sl=sl, threaded=True)  # time.time_ns: restamped
    src.start()
    try:
        deadline = time.monotonic() + 5
        got = None
        while got is None and time.monotonic() < deadline:
            got = src.read(0, None)
            time.sleep(0.005)
        assert got is not None and got.k > 0
    finally:
        src.close()


def test_real_sdk_import_path():
    """``import pyzed.sl`` is the real SDK: here it is not installed, and the error says so."""
    try:
        import pyzed.sl  # noqa: F401
    except ImportError:
        with pytest.raises(SourceError, match="Stereolabs"):
            import_sl()
    else:  # pragma: no cover - a machine with the SDK
        assert import_sl() is not None


def test_make_source_and_service_with_the_fake_sdk(tmp_path, monkeypatch):
    path = save_extrinsic(tmp_path / "cam.yaml", T_BASE_CAM, method="test")
    sl = make_fake_sl([[body(6, dx=0.005 * i)] for i in range(20)])
    pyzed = types.ModuleType("pyzed")
    pyzed.sl = sl
    monkeypatch.setitem(__import__("sys").modules, "pyzed", pyzed)
    monkeypatch.setitem(__import__("sys").modules, "pyzed.sl", sl)
    cfg = load_config(PerceptionConfig, overrides=["source=zed", f"extrinsic_path={path}"], env={})
    src = make_source(cfg)
    assert isinstance(src, ZedSource)
    src.threaded = False
    svc = PerceptionService(cfg, source=src)
    published = []
    svc._state_inbox = types.SimpleNamespace(poll=lambda: None)
    svc._parts_pub = types.SimpleNamespace(put=published.append)
    svc._status_pub = types.SimpleNamespace(put=lambda b: None)
    src.start()
    for i in range(10):
        svc.tick(i * 16_666_667)
    assert len(published) == 10
    for payload in published:
        msg = decode(payload, BodyParts)
        assert np.isfinite(msg.positions).all() and set(msg.track_ids.tolist()) == {6}
    src.close()


def test_missing_extrinsic_file_is_a_clear_error(tmp_path, monkeypatch):
    sl = make_fake_sl([])
    monkeypatch.setitem(__import__("sys").modules, "pyzed", types.SimpleNamespace(sl=sl))
    monkeypatch.setitem(__import__("sys").modules, "pyzed.sl", sl)
    cfg = load_config(PerceptionConfig, overrides=["source=zed", f"extrinsic_path={tmp_path / 'none.yaml'}"], env={})
    with pytest.raises(SourceError, match="not found: run `hcbf calibrate`"):
        make_source(cfg)
