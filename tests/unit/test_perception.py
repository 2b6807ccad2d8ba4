"""Perception: sim and replay sources, config, make_source, and the service's tick (no Zenoh)."""

from __future__ import annotations

import time

import json
import threading

import numpy as np
import pytest

from services.perception.config import PerceptionConfig
from services.perception.service import PerceptionService
from services.perception.sources import BodyPartSource, SourceError, make_source, spheres
from services.perception.sources.replay import ReplaySource
from services.perception.sources.sim import SimPersonSource
from shared.bus import Received
from shared.config import ConfigError, load_config
from shared.recording import RecordingWriter
from services.scenario import load_scenario, parse_scenario
from shared.wire import (
    SCHEMA_VERSION,
    BodyParts,
    Header,
    Keys,
    PerceptionStatus,
    RobotState,
    decode,
    encode,
    make_header,
)

MS = 1_000_000
EE = np.array([0.45, 0.0, 0.45])


class FakeClock:
    """Wall clock for stamps: returns a fixed, settable value."""

    def __init__(self, value: int = 1_700_000_000_000_000_000) -> None:
        self.value = value

    def __call__(self) -> int:
        return self.value


def robot_state(ee=EE, seq: int = 0, commanded: bool = True) -> RobotState:
    """A state of an arm the safety service commands (``commanded=False``: none applied yet)."""
    return RobotState(make_header(seq), np.zeros(7), np.zeros(7), np.asarray(ee, dtype=float), "moving",
                      last_command_stamp_ns=1_700_000_000_000_000_000 if commanded else 0)


# ------------------------------------------------------------------------------ sim source


def reference_models(name="hard", seed=0):
    return load_scenario(name, seed).make_motions()


def test_sim_frame_has_the_scenario_spheres_and_is_finite():
    clock = FakeClock()
    src = SimPersonSource("hard", 0, clock=clock)
    frame = src.read(0, robot_state())
    assert frame.names == ["red", "blue", "green"]
    assert frame.priorities.tolist() == [0, 1, 2]
    assert frame.radii.tolist() == [0.10, 0.07, 0.05]
    assert frame.positions.shape == (3, 3) and frame.velocities.shape == (3, 3)
    assert frame.track_ids.tolist() == [0, 0, 0] and frame.people == 1
    assert frame.ages_s.tolist() == [0, 0, 0] and frame.confidences.tolist() == [1, 1, 1]
    assert frame.header.stamp_ns == clock.value
    assert np.isfinite(frame.positions).all() and np.isfinite(frame.velocities).all()
    starts = [o.motion["start"] for o in load_scenario("hard", 0).obstacles]
    np.testing.assert_allclose(frame.positions, starts)
    decode(encode(frame), BodyParts)  # a valid wire message


@pytest.mark.parametrize("period_ms, substeps", [(10, 1), (50 / 3, 2), (25, 3)])
def test_sim_reproduces_the_scenario_motion_models(period_ms, substeps):
    """Same trajectory as stepping shared.motion directly with the same substeps."""
    src = SimPersonSource("hard", 3, clock=FakeClock())
    ref = reference_models("hard", 3)
    period_ns = int(round(period_ms * MS))
    src.read(0, robot_state())
    t = 0.0
    for i in range(1, 120):
        ee = EE + 0.1 * np.array([np.cos(i / 20), np.sin(i / 20), 0.0])  # a moving target
        frame = src.read(i * period_ns, robot_state(ee))
        dt = (i * period_ns - (i - 1) * period_ns) / 1e9
        h = dt / substeps
        for _ in range(substeps):
            t += h
            states = [m.step(t, h, ee) for m in ref]
        np.testing.assert_allclose(frame.positions, [s[0] for s in states], atol=1e-12)
        np.testing.assert_allclose(frame.velocities, [s[1] for s in states], atol=1e-12)
    assert src.t == pytest.approx(t)


def test_sim_spheres_approach_the_end_effector_at_most_vmax():
    src = SimPersonSource("hard", 0, clock=FakeClock())
    first = src.read(0, robot_state())
    d0 = np.linalg.norm(first.positions - EE, axis=1)
    last = first
    for i in range(1, 61):  # one second at 60 Hz
        last = src.read(int(i * 1e9 / 60), robot_state())
        assert (np.linalg.norm(last.velocities, axis=1) <= 0.15 + 1e-9).all()
    d1 = np.linalg.norm(last.positions - EE, axis=1)
    assert (d1 < d0 - 0.1).all()  # 0.15 m/s for about 1 s
    towards = np.einsum("ij,ij->i", last.velocities, EE - last.positions)
    assert (towards > 0).all()


def test_sim_holds_still_without_robot_state():
    src = SimPersonSource("hard", 0, clock=FakeClock())
    frames = [src.read(i * 16 * MS, None) for i in range(100)]
    for f in frames:
        np.testing.assert_array_equal(f.positions, frames[0].positions)
        assert not f.velocities.any()
    assert src.t == 0.0
    assert "waiting for a commanded robot" in src.detail
    # The scenario starts when the robot appears: one period later the person moves.
    moving = src.read(100 * 16 * MS, robot_state())
    assert not np.array_equal(moving.positions, frames[0].positions)
    assert src.t == pytest.approx(0.016)
    assert "t=0.0 s" in src.detail


def test_sim_holds_still_until_a_command_reaches_the_robot():
    # The bridge publishes states before the safety service runs: the scenario waits for the
    # loop to close (the state reports an applied command), as the in-process runs start.
    src = SimPersonSource("hard", 0, clock=FakeClock())
    frames = [src.read(i * 16 * MS, robot_state(commanded=False)) for i in range(50)]
    for f in frames:
        np.testing.assert_array_equal(f.positions, frames[0].positions)
        assert not f.velocities.any()
    assert src.t == 0.0 and "waiting for a commanded robot" in src.detail
    moving = src.read(50 * 16 * MS, robot_state())
    assert not np.array_equal(moving.positions, frames[0].positions)
    assert src.t == pytest.approx(0.016)


def test_sim_long_gap_is_capped_and_substepped():
    src = SimPersonSource("hard", 0, clock=FakeClock(), max_gap_s=1.0)
    ref = reference_models("hard", 0)
    src.read(0, robot_state())
    frame = src.read(10_000 * MS, robot_state())  # 10 s later (a suspended process)
    assert src.t == pytest.approx(1.0)
    t = 0.0
    for _ in range(100):
        t += 0.01
        states = [m.step(t, 0.01, EE) for m in ref]
    np.testing.assert_allclose(frame.positions, [s[0] for s in states], atol=1e-12)


def test_sim_time_parametrised_models_are_at_the_scenario_time(tmp_path):
    path = tmp_path / "lin.yaml"
    path.write_text(
        json.dumps(
            {
                "duration": 5.0,
                "obstacles": [
                    {"name": "hand", "priority": 1, "radius": 0.05,
                     "motion": {"type": "linear", "start": [0.5, 0.0, 0.5], "velocity": [0.1, 0.0, 0.0]}},
                    {"name": "head", "priority": 0, "radius": 0.1,
                     "motion": {"type": "static", "start": [0.8, 0.0, 0.9]}},
                ],
            }
        )
    )
    src = SimPersonSource(str(path), clock=FakeClock())
    assert src.read(0, None).positions[0].tolist() == [0.5, 0.0, 0.5]
    src.read(0, robot_state())
    frame = src.read(500 * MS, robot_state())
    np.testing.assert_allclose(frame.positions, [[0.55, 0.0, 0.5], [0.8, 0.0, 0.9]])
    np.testing.assert_allclose(frame.velocities, [[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])


def test_sim_bad_scenario_is_a_source_error(tmp_path):
    with pytest.raises(SourceError, match="scenario"):
        SimPersonSource("no-such-scenario")
    empty = parse_scenario({"obstacles": []}, "empty")
    with pytest.raises(SourceError, match="no obstacles"):
        SimPersonSource(empty)


# --------------------------------------------------------------------------- replay source

CELL = "cell1"
KEYS = Keys(CELL)


def parts_message(i: int, stamp_ns: int = 5) -> BodyParts:
    return BodyParts(
        header=make_header(i, stamp_ns=stamp_ns),
        names=["head", "hand"],
        track_ids=np.array([7, 7]),
        positions=np.array([[0.5 + 0.01 * i, 0.0, 0.9], [0.4, -0.1 * i, 0.5]]),
        velocities=np.array([[0.1, 0.0, 0.0], [0.0, -0.2, 0.0]]),
        radii=np.array([0.12, 0.08]),
        priorities=np.array([0, 1]),
        ages_s=np.array([0.0, 0.05]),
        confidences=np.array([0.9, 0.6]),
    )


def write_recording(path, offsets_ms, extra=True):
    base = 1_700_000_000 * 10**9
    with RecordingWriter(path, CELL) as rec:
        for i, off in enumerate(offsets_ms):
            if extra:  # other keys and a corrupt payload are ignored
                rec.write(KEYS.robot_state, encode(robot_state(seq=i)), recv_ns=base + int(off * MS))
            rec.write(KEYS.body_parts, encode(parts_message(i)), recv_ns=base + int(off * MS))
        if extra:
            rec.write(KEYS.body_parts, b"\x81\xa1x\x01", recv_ns=base + int(offsets_ms[-1] * MS))
            rec.write(Keys("other").body_parts, encode(parts_message(99)), recv_ns=base)
    return path


def index_of(frame) -> int:
    return int(round((frame.positions[0, 0] - 0.5) / 0.01))


def test_replay_keeps_the_original_timing_and_restamps(tmp_path):
    path = write_recording(tmp_path / "r.mcap", [0, 50, 100, 150])
    clock = FakeClock()
    src = ReplaySource(path, clock=clock)
    assert len(src.frames) == 4 and src.bad_records == 1
    assert src.fps == pytest.approx(20.0)
    src.start()
    t0 = 123 * MS  # any monotonic origin
    got = []
    for now_ms in range(0, 400, 5):
        clock.value += 5 * MS
        f = src.read(t0 + now_ms * MS, None)
        if f is not None:
            got.append((now_ms, index_of(f), f))
    assert [(t, i) for t, i, _ in got] == [(0, 0), (50, 1), (100, 2), (150, 3)]
    for _, i, f in got:
        ref = parts_message(i)
        np.testing.assert_array_equal(f.positions, ref.positions)
        np.testing.assert_array_equal(f.velocities, ref.velocities)
        np.testing.assert_array_equal(f.ages_s, ref.ages_s)
        np.testing.assert_array_equal(f.confidences, ref.confidences)
        assert f.names == ref.names and f.track_ids.tolist() == [7, 7]
    assert [f.header.stamp_ns for *_, f in got] == sorted({f.header.stamp_ns for *_, f in got})  # re-stamped
    assert got[0][2].header.stamp_ns != 5 and got[1][2].header.stamp_ns - got[0][2].header.stamp_ns == 50 * MS
    assert src.finished and "finished" in src.detail
    assert src.read(t0 + 10_000 * MS, None) is None


def test_replay_speed_factor(tmp_path):
    path = write_recording(tmp_path / "r.mcap", [0, 50, 100, 150])
    src = ReplaySource(path, speed=2.0, clock=FakeClock())
    src.start()
    times = [t for t in range(0, 200) if src.read(t * MS, None) is not None]
    assert times == [0, 25, 50, 75]
    assert src.fps == pytest.approx(40.0)
    slow = ReplaySource(path, speed=0.5, clock=FakeClock())
    slow.start()
    assert [t for t in range(0, 400) if slow.read(t * MS, None) is not None] == [0, 100, 200, 300]


def test_replay_skips_frames_it_is_too_late_for(tmp_path):
    path = write_recording(tmp_path / "r.mcap", [0, 10, 20, 30, 40])
    src = ReplaySource(path, clock=FakeClock())
    src.start()
    assert index_of(src.read(0, None)) == 0
    assert index_of(src.read(25 * MS, None)) == 2  # 1 was due but the service was late
    assert src.read(26 * MS, None) is None
    assert index_of(src.read(45 * MS, None)) == 4
    assert src.skipped == 2 and src.played == 3


def test_replay_loop(tmp_path):
    path = write_recording(tmp_path / "r.mcap", [0, 50, 100, 150], extra=False)
    src = ReplaySource(path, loop=True, clock=FakeClock())
    src.start()
    assert src.period_ns == 200 * MS  # last frame + one median interval
    got = [(t, index_of(f)) for t in range(0, 1000, 5) if (f := src.read(t * MS, None)) is not None]
    assert got == [(t, (t // 50) % 4) for t in range(0, 1000, 50)]
    assert src.passes == 4  # passes started after the first
    # A stall longer than a whole pass restarts the pass instead of racing through it.
    f = src.read(10_000 * MS, None)
    assert f is not None and index_of(f) == 0


def test_replay_errors(tmp_path):
    with pytest.raises(SourceError, match="replay_path"):
        ReplaySource(tmp_path / "missing.mcap")
    garbage = tmp_path / "garbage.bin"
    garbage.write_bytes(b"not a recording at all")
    with pytest.raises(SourceError, match="not an hcbf recording"):
        ReplaySource(garbage)
    with RecordingWriter(tmp_path / "empty.mcap", CELL) as rec:
        rec.write(KEYS.robot_state, encode(robot_state()))
    with pytest.raises(SourceError, match="no valid body_parts"):
        ReplaySource(tmp_path / "empty.mcap")
    path = write_recording(tmp_path / "r.mcap", [0, 50])
    with pytest.raises(SourceError, match="replay_speed"):
        ReplaySource(path, speed=0.0)


def test_replay_jsonl(tmp_path):
    path = tmp_path / "person.jsonl"
    lines = [
        "# a person waving",
        json.dumps({"t": 0.0, "parts": [{"name": "head", "position": [0.6, 0.1, 0.9], "radius": 0.12},
                                        {"name": "hand", "position": [0.5, 0.0, 0.5], "radius": 0.08,
                                         "priority": 1, "confidence": 0.5}]}),
        "",
        json.dumps({"t": 0.1, "parts": [{"name": "head", "position": [0.6, 0.1, 0.9], "radius": 0.12},
                                        {"name": "hand", "position": [0.5, 0.02, 0.5], "radius": 0.08,
                                         "priority": 1}],
                    "keypoints": {"nose": [0.62, 0.1, 0.9]}}),
        json.dumps({"t": 0.3, "parts": [{"name": "hand", "position": [0.5, 0.02, 0.5], "radius": 0.08,
                                         "velocity": [1, 2, 3]}]}),
    ]
    path.write_text("\n".join(lines) + "\n")
    src = ReplaySource(path, clock=FakeClock())
    src.start()
    got = [(t, f) for t in range(0, 400, 10) if (f := src.read(t * MS, None)) is not None]
    assert [t for t, _ in got] == [0, 100, 300]
    f0, f1, f2 = (f for _, f in got)
    assert f0.priorities.tolist() == [0, 1] and f0.confidences.tolist() == [1.0, 0.5]
    assert not f0.velocities.any()
    np.testing.assert_allclose(f1.velocities[1], [0.0, 0.2, 0.0])  # finite difference
    assert f1.keypoint_names == ["nose"] and f1.keypoints.shape == (1, 3)
    np.testing.assert_allclose(f2.velocities[0], [1, 2, 3])
    for f in (f0, f1, f2):
        decode(encode(f), BodyParts)
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps({"t": 0, "parts": [{"name": "x", "position": [0, 0, "a"], "radius": 0.1}]}))
    with pytest.raises(SourceError, match=r"bad.jsonl line 1.parts\[0\].position"):
        ReplaySource(bad)
    bad.write_text('{"t": 1}\n{"t": 0.5}\n')
    with pytest.raises(SourceError, match="line 2.t must not decrease"):
        ReplaySource(bad)


# -------------------------------------------------------------------- config / make_source


def load(*overrides: str) -> PerceptionConfig:
    return load_config(PerceptionConfig, overrides=list(overrides), env={})


def test_config_defaults():
    cfg = load()
    assert (cfg.rate_hz, cfg.source, cfg.scenario, cfg.seed, cfg.status_hz, cfg.frame) == (
        60.0, "sim", "hard", 0, 1.0, "base"
    )


@pytest.mark.parametrize(
    "overrides, field",
    [
        (["rate_hz=0"], "rate_hz"),
        (["rate_hz=.nan"], "rate_hz"),
        (["status_hz=0"], "status_hz"),
        (["status_hz=100"], "status_hz"),
        (["source=kinect"], "source"),
        (["scenario=nope"], "scenario"),
        (["seed=-1"], "seed"),
        (["source=replay"], "replay_path"),
        (["source=replay", "replay_path=/no/such/file"], "replay_path"),
        (["replay_speed=0"], "replay_speed"),
        (["replay_speed=-2"], "replay_speed"),
        (["frame="], "frame"),
    ],
)
def test_config_validation_names_the_field(overrides, field):
    with pytest.raises(ConfigError) as info:
        load(*overrides)
    assert info.value.field == field
    assert f"'{field}'" in str(info.value)


def test_make_source(tmp_path):
    assert isinstance(make_source(load()), SimPersonSource)
    path = write_recording(tmp_path / "r.mcap", [0, 50])
    src = make_source(load("source=replay", f"replay_path={path}", "replay_speed=2", "replay_loop=true"))
    assert isinstance(src, ReplaySource) and src.speed == 2.0 and src.loop
    cfg = load()
    for kind, match in [("kinect", "unknown source 'kinect'"),
                        ("rgbd", "extrinsic file .* not found")]:
        cfg.source = kind
        with pytest.raises(SourceError, match=match):
            make_source(cfg)
    cfg.source, cfg.replay_path = "replay", ""
    with pytest.raises(SourceError, match="replay_path"):
        make_source(cfg)


def test_every_source_states_its_frame(tmp_path):
    """make_source tells the source the configured frame; a recording keeps the one it was
    recorded with, a JSON Lines file takes the configured one."""
    assert make_source(load("frame=world")).read(0, robot_state()).header.frame == "world"
    recorded = parts_message(0)
    recorded.header = make_header(0, "camera", stamp_ns=5)
    path = tmp_path / "camera.mcap"
    with RecordingWriter(path, CELL) as rec:
        rec.write(KEYS.body_parts, encode(recorded), recv_ns=1)
    replay = make_source(load("frame=world", "source=replay", f"replay_path={path}"))
    replay.start()
    assert replay.read(0, None).header.frame == "camera"
    jsonl = tmp_path / "p.jsonl"
    jsonl.write_text(json.dumps({"t": 0.0, "parts": [{"name": "head", "position": [0.6, 0.1, 0.9], "radius": 0.1}]}))
    replay = make_source(load("frame=world", "source=replay", f"replay_path={jsonl}"))
    replay.start()
    assert replay.read(0, None).header.frame == "world"


# ------------------------------------------------------------- service tick, without Zenoh


class FakeLatest:
    """A subscription: ``set`` delivers a sample like the zenoh callback would."""

    def __init__(self) -> None:
        self.sample: Received | None = None
        self.n = 0
        self.callback = None
        self.gate = None
        self.closed = False

    def set(self, payload: bytes, recv_ns: int = 0) -> None:
        if self.gate is not None and not self.gate.admit(len(payload), time.monotonic_ns()):
            return
        self.n += 1
        self.sample = Received("k", payload, recv_ns, self.n)
        if self.callback is not None:
            self.callback(self.sample)

    def get(self) -> Received | None:
        return self.sample


class FakePublisher:
    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        assert isinstance(payload, bytes)
        self.payloads.append(payload)


class FakeBus:
    def __init__(self) -> None:
        self.latests: dict[str, FakeLatest] = {}
        self.pubs: dict[str, FakePublisher] = {}

    def latest(self, key: str) -> FakeLatest:
        return self.latests.setdefault(key, FakeLatest())

    def subscribe(self, key: str, callback, gate=None) -> FakeLatest:
        sub = self.latests.setdefault(key, FakeLatest())
        sub.callback, sub.gate = callback, gate
        return sub

    def publisher(self, key: str, **_kw) -> FakePublisher:
        return self.pubs.setdefault(key, FakePublisher())


class ScriptedSource(BodyPartSource):
    """Returns (or raises) what the test queued, then None."""

    name = "scripted"

    def __init__(self, items) -> None:
        super().__init__()
        self.items = list(items)
        self.started = self.closed = False

    def start(self) -> None:
        self.started = True

    def read(self, now_ns, robot_state):
        if not self.items:
            return None
        item = self.items.pop(0)
        if isinstance(item, BaseException):
            raise item
        return item

    def close(self) -> None:
        self.closed = True

    @property
    def detail(self) -> str:
        return "scripted test source"


def good_frame(stamp: int = 10) -> BodyParts:
    return spheres(stamp, ["head"], [[0.5, 0.0, 0.9]], [[0.0, 0.0, 0.0]], [0.1], [0], frame="base")


def make_service(source=None, **overrides):
    cfg = load(*[f"{k}={v}" for k, v in overrides.items()], "bus.cell=t1")
    svc = PerceptionService(cfg, threading.Event(), source=source)
    bus = FakeBus()
    svc.setup(bus, svc.keys)
    return svc, bus


def published(bus, key, cls):
    return [decode(p, cls) for p in bus.pubs[key].payloads]


def test_service_publishes_sim_body_parts_and_status():
    svc, bus = make_service()
    keys = svc.keys
    period = int(1e9 / 60)
    for i in range(120):  # two seconds, robot state appears after half a second
        if i == 30:
            bus.latests[keys.robot_state].set(encode(robot_state()))
        svc.tick(i * period)
    parts = published(bus, keys.body_parts, BodyParts)
    assert len(parts) == 120
    assert [m.header.seq for m in parts] == list(range(120))
    assert all(m.names == ["red", "blue", "green"] and m.priorities.tolist() == [0, 1, 2] for m in parts)
    np.testing.assert_array_equal(parts[0].positions, parts[29].positions)  # held still
    d = [np.linalg.norm(m.positions - EE, axis=1) for m in parts]
    assert (d[-1] < d[30] - 0.1).all()
    status = published(bus, keys.perception_status, PerceptionStatus)
    assert [s.header.seq for s in status] == [0, 1]  # at start, then once per second
    assert status[1].source == "sim" and status[1].fps == pytest.approx(60.0, rel=0.02)
    assert not status[1].stale and status[1].people == 1 and status[1].bad_frames == 0
    assert "scenario hard" in status[1].detail


def test_service_survives_a_source_that_raises_or_returns_garbage():
    nan = good_frame()
    nan.positions = np.array([[np.nan, 0.0, 0.0]])
    wrong_shape = good_frame()
    wrong_shape.positions = np.zeros((1, 2))
    negative_radius = good_frame()
    negative_radius.radii = np.array([-1.0])
    items = [
        RuntimeError("camera unplugged"),
        nan,
        {"not": "a frame"},
        wrong_shape,
        negative_radius,
        None,
        good_frame(11),
        ValueError("again"),
        good_frame(12),
    ]
    src = ScriptedSource(items)
    svc, bus = make_service(source=src)
    assert src.started
    for i in range(len(items)):
        svc.tick(i * 16 * MS)  # never raises
    parts = published(bus, svc.keys.body_parts, BodyParts)
    assert [m.header.stamp_ns for m in parts] == [11, 12]
    assert [m.header.seq for m in parts] == [0, 1]  # dropped frames leave no seq gaps
    assert svc.bad.count("frame") == 4 and svc.bad.count("source") == 2
    svc.tick(len(items) * 16 * MS + 2 * 10**9)
    last = published(bus, svc.keys.perception_status, PerceptionStatus)[-1]
    assert last.bad_frames == 4 and "2 source errors" in last.detail
    svc.teardown()
    assert src.closed


def test_service_goes_stale_when_the_source_stops():
    src = ScriptedSource([good_frame(i) for i in range(10)])
    svc, bus = make_service(source=src, status_hz=60)
    period = int(1e9 / 60)
    stale = []
    for i in range(20):
        svc.tick(i * period)
        stale.append(published(bus, svc.keys.perception_status, PerceptionStatus)[-1].stale)
    # frames at ticks 0..9; stale once more than 3 periods have passed since tick 9
    assert stale == [False] * 13 + [True] * 7
    last = published(bus, svc.keys.perception_status, PerceptionStatus)[-1]
    assert last.people == 0 and "stale" in last.detail


def test_service_sets_seq_and_current_schema_and_leaves_the_source_message_alone():
    old = good_frame(11)
    old.header = Header(stamp_ns=11, seq=42, frame="camera", schema=1)
    svc, bus = make_service(source=ScriptedSource([old]))
    svc.tick(0)
    (msg,) = published(bus, svc.keys.body_parts, BodyParts)
    assert (msg.header.seq, msg.header.frame, msg.header.schema) == (0, "camera", SCHEMA_VERSION)
    assert old.header.seq == 42  # a replay source keeps its recorded messages as they were


def test_service_status_before_any_frame_is_stale():
    svc, bus = make_service(source=ScriptedSource([]))
    svc.tick(0)
    (status,) = published(bus, svc.keys.perception_status, PerceptionStatus)
    assert status.stale and status.fps == 0.0 and status.source == "scripted"
    assert "no frame yet" in status.detail
    assert bus.pubs[svc.keys.body_parts].payloads == []


def test_service_counts_bad_robot_state_and_keeps_the_last_good_one():
    svc, bus = make_service()
    latest = bus.latests[svc.keys.robot_state]
    latest.set(encode(robot_state(ee=[0.3, 0.0, 0.3])))
    svc.tick(0)
    latest.set(b"garbage")
    svc.tick(16 * MS)
    latest.set(encode(robot_state(ee=[0.3, 0.0, 0.3]))[:-3])
    svc.tick(1010 * MS)  # status due at 1 s
    assert svc.bad.snapshot() == {"robot_state": 2}
    assert svc.source.t == pytest.approx(1.01)  # kept chasing the last good end effector
    status = published(bus, svc.keys.perception_status, PerceptionStatus)[-1]
    assert "2 bad robot_state messages" in status.detail and not status.stale


def test_stale_threshold_follows_a_slower_source(tmp_path):
    path = write_recording(tmp_path / "r.mcap", [0, 100, 200, 300], extra=False)  # 10 Hz
    cfg = load("source=replay", f"replay_path={path}")
    svc = PerceptionService(cfg, threading.Event())
    assert svc.frame_period_s == pytest.approx(0.1)
    svc.setup(FakeBus(), svc.keys)
    svc.tick(0)
    assert not svc.stale(250 * MS) and svc.stale(350 * MS)


def test_main_rejects_bad_options_before_connecting(tmp_path, capsys):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x00" * 100)
    # connect to a port nobody listens on: main must fail before it tries
    argv = ["--set", "bus.connect=[tcp/127.0.0.1:9]", "--set", "source=replay", "--set", f"replay_path={garbage}"]
    assert PerceptionService.main(argv) == 2
    assert "not an hcbf recording" in capsys.readouterr().err
    assert PerceptionService.main(["--set", "source=kinect"]) == 2
    assert "source" in capsys.readouterr().err
