"""``hcbf report`` on a hand-made recording with known answers; truncated files; --only/restamp.

The recording is written with ``shared.recording.RecordingWriter`` exactly as ``hcbf record``
writes it, with chosen receive times, so every number of the report can be checked.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hcbf import cli
from hcbf.observe.record import _restamp, resolve_streams
from hcbf.observe.report import format_report, plot_report, report
from services.monitor.dispatch import recording_to_rrd
from shared.recording import RecordingTruncatedWarning, RecordingWriter, read_recording
from shared.robot.model import RobotModel
from shared.wire import (
    BodyParts,
    JointVelocityCommand,
    Keys,
    RobotState,
    SafetyStatus,
    decode,
    encode,
    make_header,
)

pytestmark = pytest.mark.timeout(60)

KEYS = Keys("rep")
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
Q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])


def _parts(seq: int, stamp: int, x: float) -> bytes:
    return encode(
        BodyParts(
            make_header(seq, stamp_ns=stamp), ["head", "right_hand"], np.array([0, 0]),
            np.array([[x, 0.0, 0.6], [x - 0.1, -0.2, 0.4]]), np.zeros((2, 3)), np.array([0.1, 0.05]),
            np.array([0, 1]), np.zeros(2), np.ones(2),
        )
    )


def _status(seq: int, status: str, deltas=None, reason: str = "", min_h=None) -> bytes:
    return encode(
        SafetyStatus(make_header(seq, stamp_ns=T0), "hcbf", status, deltas=deltas or {1: 0.0},
                     min_h=min_h or {"head": 0.3, "right_hand": 0.2}, solve_us=50.0, stop_reason=reason)
    )


def write_recording(path, **writer_kw) -> dict:
    """10 s at 10 Hz: the person approaches then leaves; relaxed 0.3 s; one safety stop 0.2 s."""
    expected = {"latency": [], "xs": []}
    with RecordingWriter(path, KEYS.cell, **writer_kw) as w:
        for i in range(100):
            t = T0 + i * 100 * MS
            mode = "moving"
            if 60 <= i < 63:
                mode = "stopping"  # the bridge's watchdog ramp (safety kept publishing "ok")
            w.write(KEYS.robot_state, encode(RobotState(make_header(i, stamp_ns=t), Q, np.zeros(7),
                                                         np.array([0.4, 0.0, 0.4]), mode, command_age_s=0.08)), t + 1 * MS)
            x = 1.2 - 0.01 * i if i < 50 else 0.7 + 0.01 * (i - 50)
            expected["xs"].append(x)
            stamp = t + 2 * MS
            w.write(KEYS.body_parts, _parts(i, stamp, x), t + 3 * MS)
            lat_ms = 4 + (i % 5)  # 4..8 ms
            expected["latency"].append(lat_ms)
            w.write(KEYS.qdot_safe, encode(JointVelocityCommand(make_header(i), np.zeros(7), "safety", "ok",
                                                                body_parts_stamp_ns=stamp)), stamp + lat_ms * MS)
            # a second command from the same body-part frame: not a new latency sample
            w.write(KEYS.qdot_safe, encode(JointVelocityCommand(make_header(i), np.zeros(7), "safety", "ok",
                                                                body_parts_stamp_ns=stamp)), stamp + 20 * MS)
            if 20 <= i < 23:
                st = _status(i, "relaxed", {1: 0.05 * (i - 19)})
            elif 40 <= i < 42:
                st = _status(i, "stop", reason="robot state stale (0.06 s)")
            else:
                st = _status(i, "ok", min_h={"head": 0.3 - 0.001 * i, "right_hand": 0.2})
            w.write(KEYS.safety_status, st, t + 5 * MS)
        w.write(KEYS.body_parts, b"\x81\xa1x\x01", T0 + 9_990 * MS)  # not a BodyParts: rejected, counted
    return expected


def test_report_numbers(tmp_path):
    path = tmp_path / "r.mcap"
    expected = write_recording(path)
    model = RobotModel()
    rep = report(path, model=model)
    assert rep.cell == "rep" and rep.truncated == ""
    assert rep.records["robot_state"] == 100 and rep.records["qdot_safe"] == 200
    assert rep.bad_records == {"body_parts": 1}
    # distances from the robot spheres at Q, per part, minimum at the closest approach
    kin = model.compute(Q)
    xs = np.array(expected["xs"])
    pos = np.stack([np.stack([xs, np.zeros_like(xs), np.full_like(xs, 0.6)], 1),
                    np.stack([xs - 0.1, np.full_like(xs, -0.2), np.full_like(xs, 0.4)], 1)])
    radii = np.array([0.1, 0.05])
    d = np.linalg.norm(kin.sphere_positions[None, None] - pos[:, :, None], axis=3)
    surface = (d - kin.sphere_radii[None, None] - radii[:, None, None]).min(axis=2)  # (part, frame)
    head, hand = rep.body_parts
    assert (head["name"], head["priority"], hand["name"], hand["priority"]) == ("head", 0, "right_hand", 1)
    assert head["d_min_m"] == pytest.approx(surface[0].min())
    assert hand["d_min_m"] == pytest.approx(surface[1].min())
    assert head["d_min_at_s"] == pytest.approx((int(np.argmin(surface[0])) * 100 + 3 - 1) / 1000)
    assert head["frames"] == 100
    assert head["filter_min_h_m"] == pytest.approx(0.3 - 0.001 * 99)
    # relaxation: level 1 relaxed during 3 statuses of 0.1 s each
    (level1,) = rep.levels
    assert level1["level"] == 1
    assert level1["time_relaxed_s"] == pytest.approx(0.3)
    assert level1["delta_max"] == pytest.approx(0.15)
    assert rep.status_time_s["relaxed"] == pytest.approx(0.3)
    assert rep.status_time_s["stop"] == pytest.approx(0.2)
    # stops and causes: one safety stop (0.2 s), one watchdog ramp of the bridge (0.3 s)
    causes = {s["cause"]: s for s in rep.stops}
    assert causes["safety: robot state stale (0.06 s)"]["count"] == 1
    assert causes["safety: robot state stale (0.06 s)"]["total_s"] == pytest.approx(0.2)
    bridge = next(c for c in causes if c.startswith("robot_bridge: mode stopping"))
    assert causes[bridge]["total_s"] == pytest.approx(0.3)
    assert len(rep.stops) == 2
    # latency: first command per body-part frame only
    lat = np.array(expected["latency"], dtype=float)
    assert rep.latency_ms["samples"] == 100
    assert rep.latency_ms["p50"] == pytest.approx(np.percentile(lat, 50))
    assert rep.latency_ms["p99"] == pytest.approx(np.percentile(lat, 99))
    assert rep.latency_ms["max"] == pytest.approx(8.0)
    text = format_report(rep)
    assert "head" in text and "level 1: relaxed 0.30 s" in text and "robot state stale" in text
    json.dumps(rep.to_dict())  # JSON-able (non-finite -> null)
    plot_report(rep, tmp_path / "r.png")
    assert (tmp_path / "r.png").stat().st_size > 10_000


def test_truncated_recording_is_read_to_the_last_whole_chunk(tmp_path, capsys):
    from mcap.reader import make_reader

    path = tmp_path / "t.mcap"
    write_recording(path, fsync_interval_s=0.0)  # one chunk per message, as a crash-prone writer on a slow cell
    whole = list(read_recording(path))
    with open(path, "rb") as f:
        last_chunk = max(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    data = path.read_bytes()
    path.write_bytes(data[: last_chunk + 30])  # the recorder was killed while writing the last chunk
    with pytest.warns(RecordingTruncatedWarning, match="incomplete recording"):
        cut = list(read_recording(path))
    assert cut == whole[:-1]
    rep = report(path)
    assert "incomplete recording" in rep.truncated
    assert rep.records["robot_state"] == 100 and rep.bad_records == {}  # the bad last record was the cut one
    assert cli.main(["report", str(path), "--json", str(tmp_path / "t.json")]) == 0
    io = capsys.readouterr()
    assert "WARNING" in io.out and "incomplete recording" in io.err
    assert json.loads((tmp_path / "t.json").read_text())["truncated"]


def test_report_cli_errors_and_rrd(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "missing.mcap")]) == 2
    (tmp_path / "junk").write_bytes(b"not a recording")
    assert cli.main(["report", str(tmp_path / "junk")]) == 2
    assert "not an hcbf recording" in capsys.readouterr().err
    path = tmp_path / "r.mcap"
    write_recording(path)
    counts = recording_to_rrd(path, tmp_path / "r.rrd")
    assert counts["bad"] == 1 and counts["robot_state"] == 100
    from rerun.chunk import RrdReader

    entities = {c.entity_path for c in RrdReader(tmp_path / "r.rrd").stream().to_chunks()}
    assert {"/world/person/parts", "/world/robot/spheres", "/timeseries/latency_ms", "/timeseries/distance/head",
            "/timeseries/rate_hz/robot_state", "/timeseries/bad_messages/monitor/body_parts"} <= entities


def test_resolve_streams():
    assert resolve_streams(None, KEYS) is None
    assert resolve_streams(["body_parts,robot/state", "hcbf/rep/safety/qdot_safe"], KEYS) == {
        "body_parts", "robot_state", "qdot_safe"}
    with pytest.raises(ValueError, match="not a stream"):
        resolve_streams(["bodyparts"], KEYS)


def test_restamp_moves_every_stamp_through_the_same_map():
    shift = lambda t: 0 if t == 0 else t + 5  # noqa: E731
    cmd = JointVelocityCommand(make_header(3, stamp_ns=100), np.zeros(7), "safety", "ok",
                               body_parts_stamp_ns=90, state_stamp_ns=0)
    out = decode(_restamp(encode(cmd), JointVelocityCommand, shift), JointVelocityCommand)
    assert (out.header.stamp_ns, out.body_parts_stamp_ns, out.state_stamp_ns, out.header.seq) == (105, 95, 0, 3)
    st = RobotState(make_header(1, stamp_ns=10), Q, np.zeros(7), np.zeros(3), "moving",
                    last_command_stamp_ns=7, last_body_parts_stamp_ns=0)
    out = decode(_restamp(encode(st), RobotState, shift), RobotState)
    assert (out.header.stamp_ns, out.last_command_stamp_ns, out.last_body_parts_stamp_ns) == (15, 12, 0)
    assert np.array_equal(out.q, Q)
