"""hcbf.observe: the rerun logger (through ``hcbf sim --rerun``), skeletons, colours.

Headless only: recordings go to files (``rr.FileSink``) and are read back with
``rerun.chunk.RrdReader``; no viewer is ever spawned.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from hcbf import cli
from services.monitor.rerun_log import CellLogger, h_colors, open_stream
from hcbf.observe.sim import SimRerunRecorder
from services.monitor.skeleton import skeleton_strips
from hcbf.sim import run_simulation
from shared.robot.model import RobotModel
from services.scenario import load_scenario

pytestmark = pytest.mark.timeout(120)


@pytest.fixture
def strict_rerun():
    """Logging mistakes (a bad component value) raise instead of warning."""
    before = rr.strict_mode()
    rr.set_strict_mode(True)
    try:
        yield
    finally:
        rr.set_strict_mode(before)


def read_rrd(path) -> tuple[dict[str, int], dict[str, int], dict[str, list]]:
    """(temporal rows per entity, static rows per entity, scalar values per series entity)."""
    temporal: dict[str, int] = defaultdict(int)
    static: dict[str, int] = defaultdict(int)
    values: dict[str, list] = defaultdict(list)
    reader = RrdReader(path)
    assert [s.kind for s in reader.recordings()] == ["recording"]
    assert len(reader.blueprints()) == 1  # the default layout travels with the file
    for ch in reader.stream().to_chunks():
        if ch.is_static:
            static[ch.entity_path] += ch.num_rows
            continue
        temporal[ch.entity_path] += ch.num_rows
        batch = ch.to_record_batch()
        if "Scalars:scalars" in batch.schema.names:
            times = batch.column("time").to_pylist()
            for t, v in zip(times, batch.column("Scalars:scalars").to_pylist()):
                values[ch.entity_path].append((t, v[0]))
    for series in values.values():
        series.sort(key=lambda tv: tv[0])
    return dict(temporal), dict(static), dict(values)


def test_sim_recording_has_the_entities_and_one_sample_per_step(tmp_path, strict_rerun):
    scenario = load_scenario("hard", seed=1)
    model = RobotModel()
    steps = []
    path = tmp_path / "sim.rrd"
    with SimRerunRecorder(path, model=model, scene_hz=25.0) as recorder:
        def on_step(rec):
            steps.append(rec)
            recorder(rec)

        result = run_simulation(scenario, "hcbf", seed=1, duration=1.0, on_step=on_step, model=model)
    n = result.steps
    assert n == len(steps) == 100
    temporal, static, values = read_rrd(path)

    # the FR3 from the project's URDF, its frames attached to the scene, link axes
    assert "/world/robot/urdf/fr3" in static
    assert static["/tf_static"] == 10  # 7 revolute joints + the fixed flange, hand and hand TCP
    assert "/world/robot/base" in static and "/world" in static
    for i in range(8):
        assert f"/world/robot/frames/fr3_link{i}" in static

    # one time-series sample per step
    for j in range(1, 8):
        assert temporal[f"/timeseries/qdot/joint{j}/perf"] == n
        assert temporal[f"/timeseries/qdot/joint{j}/safe"] == n
    for name in ("red", "blue", "green"):
        assert temporal[f"/timeseries/distance/{name}"] == n
        assert temporal[f"/timeseries/min_h/{name}"] == n
    for level in (0, 1, 2):
        assert temporal[f"/timeseries/delta/level{level}"] == n
    for entity in ("safety/status", "safety/solve_us", "safety/iterations", "tracking_error_m"):
        assert temporal[f"/timeseries/{entity}"] == n, entity

    # the 3D scene decimated to 25 Hz on the simulation clock: 1 s -> 25 frames
    frames = math.ceil(1.0 * 25)
    for entity in ("robot/links", "robot/spheres", "robot/ee", "person/parts", "person/velocity", "person/skeleton"):
        assert temporal[f"/world/{entity}"] == frames, entity
    assert temporal["/world/robot/joint_transforms"] == 7 * frames
    assert temporal.get("/log/safety", 0) >= 1

    # values and times are the loop's own
    got = values["/timeseries/qdot/joint1/safe"]
    assert [t.total_seconds() for t, _ in got] == pytest.approx([s.t for s in steps])
    assert [v for _, v in got] == pytest.approx([float(s.qdot_safe[0]) for s in steps])
    status = [v for _, v in values["/timeseries/safety/status"]]
    assert status == [{"ok": 0, "relaxed": 1, "degraded": 2, "infeasible": 3}[s.result.status] for s in steps]
    delta1 = [v for _, v in values["/timeseries/delta/level1"]]
    assert delta1 == pytest.approx([s.result.deltas.get(1, 0.0) for s in steps])
    # distance per body part: smallest surface distance over the robot spheres
    s0 = steps[0]
    kin = model.compute(s0.q)
    d = np.linalg.norm(kin.sphere_positions[None] - s0.obstacles.positions[:, None], axis=2)
    expected = (d - kin.sphere_radii[None] - s0.obstacles.radii[:, None]).min(axis=1)
    assert values["/timeseries/distance/red"][0][1] == pytest.approx(expected[0])


def test_hcbf_sim_rerun_flag_writes_the_same_recording(tmp_path, capsys):
    out = tmp_path / "run.rrd"
    assert cli.main(["sim", "--scenario", "easy", "--duration", "0.3", "--rerun", str(out)]) == 0
    assert "rerun recording of 30 steps" in capsys.readouterr().out
    temporal, static, _ = read_rrd(out)
    assert temporal["/timeseries/qdot/joint7/safe"] == 30
    assert "/world/robot/spheres" in temporal and "/world/robot/urdf/fr3" in static


def test_scene_decimation_keeps_the_average_rate(tmp_path):
    rec = open_stream(save=tmp_path / "d.rrd")
    logger = CellLogger(rec, time_kind="duration", scene_hz=20.0)
    q = RobotModel().q_mid
    for i in range(250):  # 50 Hz for 5 s
        logger.robot_state(i * 20_000_000, q)
    assert logger.scene_frames["robot"] == 100  # 20 Hz, not 50 / ceil(50 / 20) = 16.7 Hz
    logger.robot_state(0, q)  # a jump backwards restarts the schedule
    assert logger.scene_frames["robot"] == 101
    logger.close()


def test_logger_handles_empty_and_missing_inputs(tmp_path, strict_rerun):
    rec = open_stream(save=tmp_path / "e.rrd")
    logger = CellLogger(rec, time_kind="timestamp")
    t = 1_700_000_000_000_000_000
    empty = np.zeros((0, 3))
    logger.body_parts(t, [], empty, empty, np.zeros(0), [])  # nobody there, no robot yet
    logger.robot_state(t, RobotModel().q_mid)
    assert np.all(np.isinf(logger.sphere_h()))
    logger.robot_state(t + 1, np.full(7, np.nan))  # ignored, never logged
    logger.command(t, "controller", np.zeros(7), p_des=np.array([0.4, 0.0, 0.4]))
    logger.safety_status(t, "stop", stop_reason="robot state stale", deltas={}, min_h={})
    logger.scalar("timeseries/x", t, float("nan"))  # skipped
    logger.close()
    temporal, _, _ = read_rrd(tmp_path / "e.rrd")
    assert "/timeseries/x" not in temporal
    assert temporal["/log/safety"] == 1


def test_open_stream_needs_a_sink():
    with pytest.raises(ValueError, match="no rerun sink"):
        open_stream()


def test_h_colors_red_at_the_boundary_green_when_safe():
    c = h_colors(np.array([-0.1, 0.0, 0.125, 0.25, 1.0, np.inf]), h_safe=0.25)
    assert tuple(c[0]) == tuple(c[1]) and c[0][0] == 255 and c[0][1] == 0  # red
    assert c[2][0] == 255 and c[2][1] > 150  # yellow half way
    assert c[3][0] == 0 and c[3][1] > 150 and tuple(c[3]) == tuple(c[4]) == tuple(c[5])  # green


def test_skeleton_joins_known_names_per_person():
    names = ["NOSE", "NECK", "LEFT_SHOULDER", "LEFT_ELBOW", "LEFT_WRIST", "mystery"]
    pts = np.arange(18, dtype=float).reshape(6, 3)
    strips = skeleton_strips(names, pts)
    pairs = {(tuple(s[0]), tuple(s[1])) for s in strips}
    expected = {("NECK", "LEFT_SHOULDER"), ("LEFT_SHOULDER", "LEFT_ELBOW"), ("LEFT_ELBOW", "LEFT_WRIST")}
    assert pairs == {(tuple(pts[names.index(a)]), tuple(pts[names.index(b)])) for a, b in expected}
    # two people: never joined across track ids; head-hand only when no arm is known
    parts = ["head", "right_hand", "head", "right_hand"]
    strips = skeleton_strips(parts, np.arange(12.0).reshape(4, 3), groups=[0, 0, 1, 1])
    assert len(strips) == 2
    assert skeleton_strips(["head", "right_hand", "right_elbow"], np.zeros((3, 3))) == []
    with pytest.raises(ValueError):
        skeleton_strips(["a"], np.zeros((2, 3)))


def test_keypoints_and_skeleton_from_a_camera_like_source(tmp_path, strict_rerun):
    rec = open_stream(save=tmp_path / "k.rrd")
    logger = CellLogger(rec, time_kind="duration", scene_hz=1000.0)
    kp_names = ["NECK", "LEFT_SHOULDER", "LEFT_ELBOW", "LEFT_WRIST"]
    kp = np.array([[0.8, 0.0, 1.4], [0.8, 0.2, 1.4], [0.7, 0.3, 1.2], [0.6, 0.3, 1.0]])
    parts = dict(names=["head", "left_hand"], positions=kp[[0, 3]], velocities=np.zeros((2, 3)),
                 radii=np.array([0.1, 0.05]), priorities=[0, 1])
    logger.body_parts(0, **parts, keypoints=kp, keypoint_names=kp_names, track_ids=[0, 0])
    logger.body_parts(10_000_000, **parts)  # keypoints gone: cleared, not left standing
    logger.close()
    lengths = {}
    for ch in RrdReader(tmp_path / "k.rrd").stream().to_chunks():
        if ch.is_static:
            continue
        batch = ch.to_record_batch()
        for name in ("Points3D:positions", "LineStrips3D:strips"):
            if name in batch.schema.names:
                lengths[ch.entity_path] = [len(v or []) for v in batch.column(name).to_pylist()]
    assert lengths["/world/person/keypoints"] == [4, 0]
    assert lengths["/world/person/skeleton"][0] == 3  # neck-shoulder-elbow-wrist


def test_capsule_geometry_and_margins_are_drawn(tmp_path, capsys, strict_rerun):
    """A fr3_hand scenario with perception latency: capsules (not spheres), the margin per part."""
    scen = tmp_path / "late.yaml"
    scen.write_text(
        "duration: 0.3\ndt: 0.01\nrobot: {geometry: fr3_hand}\n"
        "perception: {rate_hz: 30, latency_s: 0.05}\n"
        "obstacles: [{name: hand, priority: 1, radius: 0.05,"
        " motion: {type: linear, start: [0.8, 0.0, 0.5], velocity: [-0.5, 0.0, 0.0]}}]\n"
    )
    out = tmp_path / "late.rrd"
    assert cli.main(["sim", "--scenario", str(scen), "--rerun", str(out)]) == 0
    temporal, static, values = read_rrd(out)
    assert "/world/robot/capsules" in temporal and "/world/robot/spheres" not in temporal
    assert "/world/person/margins" in temporal
    margins = [v for _, v in values["/timeseries/margin/hand"]]
    # 2.0 m/s (a hand) times the reaction time: at least one dt, at most 1/30 + latency + dt
    assert min(margins) >= 2.0 * 0.01 - 1e-9 and max(margins) <= 2.0 * (1 / 30 + 0.05 + 0.01) + 1e-9


def test_rerun_capsule_quaternions_map_z_onto_the_axis() -> None:
    from services.monitor.rerun_log.quaternions import _z_to

    rng = np.random.default_rng(0)
    axes = np.vstack([rng.normal(size=(20, 3)), [[0, 0, -1.0], [0, 0, 2.0]]])
    for axis, (x, y, z, w) in zip(axes, _z_to(axes)):
        # rotate +z by the quaternion
        v = np.array([0.0, 0.0, 1.0])
        u = np.array([x, y, z])
        rotated = v + 2 * np.cross(u, np.cross(u, v) + w * v)
        np.testing.assert_allclose(rotated, axis / np.linalg.norm(axis), atol=1e-12)
