"""In-process closed loop: the hard-scenario safety claim, tracking, the CLI JSON contract."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hcbf.sim import run_simulation
from shared.robot.kinematic import KinematicArm
from shared.robot.model import RobotModel
from services.scenario import builtin_scenario, parse_scenario

SEEDS = range(6)


def test_kinematic_arm_respects_velocity_and_acceleration_limits():
    model = RobotModel()
    arm = KinematicArm.for_model(model, np.array([0, -0.3, 0, -2.2, 0, 2.0, 0.785]))
    cmd = np.full(7, 100.0)
    prev = arm.dq.copy()
    for _ in range(500):
        arm.step(cmd, 0.001)
        assert np.all(np.abs(arm.dq) <= model.v_max + 1e-12)
        assert np.all(np.abs(arm.dq - prev) <= model.a_max * 0.001 + 1e-12)
        assert np.all(arm.q >= model.q_min) and np.all(arm.q <= model.q_max)
        prev = arm.dq.copy()
    # Garbage commands are never integrated.
    q = arm.q.copy()
    arm.dq[:] = 0
    arm.step(np.full(7, np.nan), 0.001)
    assert arm.non_finite_commands == 1 and np.all(np.isfinite(arm.q)) and np.allclose(arm.q, q)


def test_tracking_without_obstacles():
    sc = parse_scenario({"duration": 12.0, "dt": 0.01, "obstacles": []}, "free")
    res = run_simulation(sc, "hcbf")
    assert res.status_counts == {"ok": res.steps}
    assert res.rmse < 0.03, res.rmse  # includes the initial transient from q0 onto the circle


@pytest.mark.slow
@pytest.mark.timeout(900)  # 12 runs of 2000 steps: a guard against hangs, not a timing assertion
def test_hard_scenario_hcbf_never_violates_red_and_cbf_is_reported(capsys):
    report = []
    for seed in SEEDS:
        sc = builtin_scenario("hard", seed)
        hcbf = run_simulation(sc, "hcbf", seed=seed)
        cbf = run_simulation(builtin_scenario("hard", seed), "cbf", seed=seed)
        red = next(o for o in hcbf.obstacles if o["name"] == "red")
        assert not red["violated"], f"seed {seed}: hcbf violated red (h_min {red['h_min']:.4f})"
        assert all(np.isfinite(o["d_min"]) for o in hcbf.obstacles + cbf.obstacles)
        report.append(
            (seed, {o["name"]: o["violated"] for o in hcbf.obstacles}, {o["name"]: o["violated"] for o in cbf.obstacles})
        )
    with capsys.disabled():
        print("\nhard scenario violations (seed, hcbf, cbf):")
        for row in report:
            print("  ", row)


def test_cli_json_contract(tmp_path):
    out = tmp_path / "run.json"
    proc = subprocess.run(
        [sys.executable, "-m", "hcbf.cli", "sim", "--scenario", "hard", "--method", "hcbf", "--seed", "1",
         "--duration", "1.0", "--json", str(out)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    for key, kind in [("scenario", str), ("method", str), ("seed", int), ("steps", int), ("dt", float),
                      ("rmse", float), ("obstacles", list), ("delta_max", dict), ("status_counts", dict),
                      ("solve_us", dict)]:
        assert isinstance(data[key], kind), key
    assert data["steps"] == 100 and data["seed"] == 1 and data["method"] == "hcbf"
    for o in data["obstacles"]:
        assert {"name", "priority", "d_min", "violated"} <= set(o)
    assert set(data["delta_max"]) == {"1", "2"}
    assert set(data["solve_us"]) >= {"median", "p99"}


def test_cli_rejects_bad_scenario(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration: 1\nobstacles: [{name: a, priority: 0, radius: -1, motion: {type: static, start: [1,1,1]}}]\n")
    proc = subprocess.run(
        [sys.executable, "-m", "hcbf.cli", "sim", "--scenario", str(bad)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "obstacles[0].radius" in proc.stderr
