"""franky / pylibfranka backends against their fakes, one vendor per process (they cannot be
imported together), and the adversarial qdot_safe suite with libfranka's checks at 1 kHz."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from hcbf.bench.recorded import FIXTURE

SCRIPT = textwrap.dedent(
    """
    import json, logging, sys
    logging.disable(logging.WARNING)
    import numpy as np
    from services.robot_bridge.adversarial import cases, run_case
    from services.robot_bridge.backends import BackendError, BackendUnavailable
    from services.robot_bridge.config import RobotBridgeConfig
    backend = sys.argv[1]
    out = {"cases": {}}
    for name, events in cases(recorded=sys.argv[2]).items():
        r = run_case(backend, events)
        out["cases"][name] = {"reflexes": r.errors, "acc": float(r.max_abs_acc.max()), "jerk": float(r.max_abs_jerk.max()),
                              "rest": r.time_to_rest_ms, "ideal": r.ideal_rest_ms, "faults": r.faults}
    # an unreachable robot: a clear start-up error naming robot_ip
    cfg = RobotBridgeConfig(backend=backend, robot_ip="192.0.2.1")
    if backend == "franky":
        from services.robot_bridge.backends.franky_backend import FrankyBackend as B
        from services.robot_bridge.fakes.franky import FakeFranky as F
    else:
        from services.robot_bridge.backends.pylibfranka_backend import PylibfrankaBackend as B
        from services.robot_bridge.fakes.pylibfranka import FakeLibfranka as F
    try:
        B(cfg, F(cfg.q0, reachable=False)).start()
    except BackendUnavailable as exc:
        out["unreachable"] = str(exc)
    # a reflex latches a fault; recovery clears it (the fake's vendor exception types)
    fake = F(cfg.q0)
    be = B(cfg, fake)
    be.start()
    if backend == "franky":
        fake.advance(1)
    be.read()
    try:
        if backend == "franky":  # franky's own Ruckig smooths any target: a reflex comes from the robot
            be.write(np.zeros(7))  # a motion runs
            fake.advance(1)
            fake.arm.cycle(np.full(7, 0.5))
        else:
            be.write(np.full(7, 0.5))  # a velocity jump: libfranka's discontinuity reflex
            be.read()
        be.read()
        out["reflex"] = ""
    except BackendError as exc:
        out["reflex"] = str(exc)
    be.recover()
    if backend == "franky":
        fake.advance(1)
    be.read()
    out["recovered"] = not fake.arm.error
    out["uses_real_vendor_classes"] = fake.real is not None
    print(json.dumps(out))
    """
)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("backend", ["sim", "franky", "pylibfranka"])
def test_adversarial_streams_give_zero_reflexes(backend):
    if backend == "sim":
        from services.robot_bridge.adversarial import cases, run_case

        for name, events in cases(recorded=FIXTURE).items():
            r = run_case("sim", events)
            assert r.reflex_errors == 0, (name, r.errors)
            if r.time_to_rest_ms is not None:
                assert r.time_to_rest_ms <= r.ideal_rest_ms + 5.0, name
        return
    proc = subprocess.run([sys.executable, "-c", SCRIPT, backend, str(FIXTURE)], capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for name, c in out["cases"].items():
        assert c["reflexes"] == [], (name, c)
        assert c["acc"] <= 9.9 + 1e-6 and c["jerk"] <= 4950.0 + 1e-3, (name, c)
        if c["rest"] is not None:
            assert c["rest"] <= c["ideal"] + 5.0, (name, c)
    assert "recorded_stack_run" in out["cases"]
    assert out["cases"]["late_state_stamps"]["acc"] == 0.0  # a command from an old state never moves
    assert out["cases"]["future_stamps"]["acc"] == 0.0
    assert "robot_ip" in out["unreachable"] and "192.0.2.1" in out["unreachable"]
    assert "joint_motion_generator_velocity_discontinuity" in out["reflex"]
    assert out["recovered"]


def test_missing_vendor_package_names_the_install(monkeypatch):
    from services.robot_bridge.backends import BackendUnavailable
    from services.robot_bridge.backends.vendor import load_vendor
    from services.robot_bridge.config import RobotBridgeConfig

    monkeypatch.setitem(sys.modules, "franky", None)  # import franky -> ImportError
    with pytest.raises(BackendUnavailable) as info:
        load_vendor("franky", RobotBridgeConfig(backend="franky", robot_ip="10.0.0.2"))
    assert "fr3-franky" in str(info.value) and "backend: sim" in str(info.value)


def test_recorded_stack_run_fixture_is_a_real_qdot_safe_stream():
    """The bench's recorded case: a secure stack's own commands while the arm moves, with
    advancing sequence numbers (its end is a safety service that stops talking)."""
    import numpy as np

    from services.robot_bridge.adversarial import recorded_events

    events = recorded_events(FIXTURE)
    assert len(events) > 500
    seqs = [e.seq for e in events]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    speeds = np.array([np.abs(e.qdot).max() for e in events])
    assert speeds.max() > 0.05 and np.all(np.isfinite(speeds))
    assert (events[-1].t_ms - events[0].t_ms) > 3000


def test_recorded_case_names_a_missing_fixture(tmp_path):
    from services.robot_bridge.adversarial import recorded_events

    with pytest.raises(FileNotFoundError, match="python -m hcbf.bench.recorded --record"):
        recorded_events(tmp_path / "nope.mcap")
