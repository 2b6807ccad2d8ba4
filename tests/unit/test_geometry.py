"""Barrier geometry as data: presets, exact capsule/box rows, coverage, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from services.safety.barrier import SphereObstacles, geometry_rows
from services.safety.environment import Environment
from services.safety.filter import FilterConfig, HierarchicalCBFFilter
from services.safety.step import SafetyStep
from shared.robot.coverage import coverage
from shared.robot.geometry import (
    GeometryError,
    load_collision_model,
    preset_names,
    reference_capsules,
)
from shared.robot.model import RobotModel

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def hand() -> RobotModel:
    return RobotModel(geometry="fr3_hand")


def _point_segment(p, a, b):
    ab = b - a
    s = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0, 1)
    return np.linalg.norm(p - (a + s * ab))


def test_presets_exist_and_paper_matches_the_sphere_model() -> None:
    assert {"paper", "fr3_hand", "fr3_flange"} <= set(preset_names())
    paper, legacy = RobotModel(geometry="paper"), RobotModel()
    q = paper.q_mid
    np.testing.assert_allclose(paper.compute(q).sphere_positions, legacy.compute(q).sphere_positions, atol=1e-12)
    np.testing.assert_allclose(paper.sphere_radii, legacy.sphere_radii)


def test_fr3_hand_encloses_the_reference_model() -> None:
    report = coverage(load_collision_model("fr3_hand"), samples=20, points_per_config=500, seed=1)
    assert report["uncovered_fraction"] == 0.0 and report["max_gap_m"] <= 0.0
    assert set(report["by_link"]) == {f"fr3_link{i}" for i in range(8)} | {"fr3_hand"}
    # The paper's spheres do not (what the issue measured): link 0/1 and the hand are bare.
    paper = coverage(load_collision_model("paper"), samples=5, points_per_config=500, seed=1)
    assert paper["uncovered_fraction"] > 0.3 and paper["by_link"]["fr3_link1"]["uncovered_fraction"] > 0.9
    assert paper["by_link"]["fr3_hand"]["max_gap_m"] > 0.05


def test_reference_points_lie_on_franka_capsules_at_home() -> None:
    """The reference conversion (centre, axis, length, yaw) against hand-worked endpoints."""
    ref = {p.name: p for p in reference_capsules()}
    link1 = ref["ref_fr3_link1_1"]
    np.testing.assert_allclose(link1.a, [0, 0, -0.333], atol=1e-12)
    np.testing.assert_allclose(link1.b, [0, 0, -0.05], atol=1e-12)
    side = ref["ref_fr3_link7_9"]  # (0.06, 0, 0.082) along x, in link7 rotated +pi/4
    mid = 0.5 * (np.array(side.a) + np.array(side.b))
    np.testing.assert_allclose(mid, [0.06 / np.sqrt(2), 0.06 / np.sqrt(2), 0.082], atol=1e-12)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000))
def test_h_is_the_true_surface_distance(seed: int) -> None:
    rng = np.random.default_rng(seed)
    model = RobotModel(geometry=load_collision_model("fr3_hand", [
        {"type": "box", "name": "part", "center": [0, 0, 0.2], "half_extents": [0.03, 0.05, 0.04],
         "axes": [[1, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]]}]))
    q = model.random_configuration(rng)
    g = model.compute(q).geometry
    p = rng.uniform([-0.6, -0.6, 0.0], [0.8, 0.6, 1.2], size=(4, 3))
    r = rng.uniform(0.02, 0.1, size=4)
    obs = SphereObstacles(p, np.zeros((4, 3)), r, np.zeros(4, dtype=int))
    rows = geometry_rows(g, obs, np.ones(4), 0.0)
    for i in range(4):
        for j in range(len(g)):
            if g.kind[j] == 2:  # box: brute force over a dense grid of the box
                u = np.linspace(-1, 1, 41)
                grid = np.stack(np.meshgrid(u, u, u), -1).reshape(-1, 3) * g.half[j]
                pts = g.a[j] + grid @ g.axes[j]
                local = g.axes[j] @ (p[i] - g.a[j])
                inside = np.all(np.abs(local) < g.half[j])
                true = -np.min(g.half[j] - np.abs(local)) if inside else np.linalg.norm(pts - p[i], axis=1).min()
                assert rows.h[i, j] == pytest.approx(true - r[i], abs=0.003)
            else:
                true = _point_segment(p[i], g.a[j], g.b[j]) - g.radius[j] - r[i]
                assert rows.h[i, j] == pytest.approx(true, abs=1e-9)


@pytest.mark.parametrize("seed", range(8))
def test_capsule_and_box_rows_equal_finite_differences(seed: int) -> None:
    """dh/dt along qdot (from the rows) == (h(q + e qdot) - h(q - e qdot)) / 2e, pdot = 0."""
    rng = np.random.default_rng(seed)
    model = RobotModel(geometry=load_collision_model("fr3_hand", [
        {"type": "box", "name": "part", "center": [0.02, 0, 0.18], "half_extents": [0.03, 0.05, 0.04],
         "axes": [[0, 1, 0], [1, 0, 0], [0, 0, -1]]}]))
    q = model.random_configuration(rng, margin=0.1)
    qdot = rng.normal(size=7)
    p = model.compute(q).sphere_positions[rng.integers(0, len(model.sphere_names), 3)] + rng.normal(0, 0.25, (3, 3))
    obs = SphereObstacles(p, np.zeros((3, 3)), np.full(3, 0.02), np.zeros(3, dtype=int))
    rows = geometry_rows(model.compute(q).geometry, obs, np.ones(3), 0.0)
    e = 1e-6
    hp = geometry_rows(model.compute(q + e * qdot).geometry, obs, np.ones(3), 0.0).h
    hm = geometry_rows(model.compute(q - e * qdot).geometry, obs, np.ones(3), 0.0).h
    fd = ((hp - hm) / (2 * e)).reshape(-1)
    np.testing.assert_allclose(rows.C @ qdot, fd, atol=1e-5)


def test_fixed_primitives_are_unactuated_not_infeasible(hand: RobotModel) -> None:
    """A hand on the base (link0) or at the shoulder column (link1): no joint can help."""
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    kin = hand.compute(q)
    obs = SphereObstacles(np.array([[-0.07, 0.0, 0.1], [0.0, 0.09, 0.2]]), np.zeros((2, 3)), np.full(2, 0.04),
                          np.array([0, 1]))
    step = SafetyStep(hand)
    res = step(q, np.zeros(7), obs, kin=kin)
    assert res.unactuated_violations >= 2
    assert res.status == "ok" and np.allclose(res.qdot, 0.0)
    assert res.h.min() < 0  # still reported as violated


def test_environment_plane_and_box_are_never_relaxed(hand: RobotModel) -> None:
    """Pushing the hand down into the table: the filter stops it at the table, in every mode."""
    q = np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785])
    kin = hand.compute(q)
    J = kin.ee_jacobian
    down = np.linalg.pinv(J) @ np.array([0.0, 0.0, -0.5])
    ee_z = kin.ee_position[2]
    table = Environment.from_config([{"type": "plane", "name": "table", "normal": [0, 0, 1],
                                      "point": [0, 0, ee_z - 0.19]}])
    for mode in ("hcbf", "cbf"):
        step = SafetyStep(hand, FilterConfig(mode=mode), environment=table)
        res = step(q, down, SphereObstacles.empty(), kin=kin)
        assert set(res.environment_h) == {"table"}
        rows = table.rows(kin.geometry, 1.0, step.config.epsilon)
        assert np.all(rows.C[rows.actuated] @ res.qdot >= rows.lower[rows.actuated] - 1e-5)
    fixture = Environment.from_config([{"type": "box", "name": "fixture", "center": list(kin.ee_position + [0, 0, -0.3]),
                                        "half_extents": [0.1, 0.1, 0.05]}])
    rows = fixture.rows(kin.geometry, 1.0, 0.0)
    assert rows.h.min() > 0 and rows.C.shape == (len(kin.geometry), 7)


def test_environment_infeasible_cycle_stops() -> None:
    """A table above the hand (impossible to satisfy): never relaxed, so the command stops."""
    model = RobotModel(geometry="fr3_hand")
    q = model.q_mid
    env = Environment.from_config([{"type": "plane", "name": "ceiling", "normal": [0, 0, -1], "point": [0, 0, 0.1]}])
    res = SafetyStep(model, environment=env)(q, np.full(7, 0.5), SphereObstacles.empty())
    assert res.stage in ("stop", "last_resort") and res.status == "infeasible"
    assert res.environment_h["ceiling"] < 0


@pytest.mark.parametrize(
    "text, reason",
    [
        ("primitives: [{type: sphere, link: fr3_link9, center: [0,0,0], radius: 0.1}]", "unknown link"),
        ("primitives: [{type: sphere, link: fr3_link3, center: [0,0,0], radius: -0.1}]", "radius"),
        ("primitives: [{type: capsule, link: fr3_link3, a: [0,0,0], b: [0,0,0], radius: 0.1}]", "degenerate"),
        ("primitives: [{type: cone, link: fr3_link3}]", "type must be"),
        ("primitives: [{type: box, link: tool, center: [0,0,0], half_extents: [1,1,1], axes: [[1,0,0],[1,0,0],[0,0,1]]}]",
         "orthogonal"),
        ("primitives: [{type: sphere, link: fr3_link3, center: [0,0,0], radius: 0.1, colour: red}]", "unknown field"),
    ],
)
def test_bad_collision_models_name_file_entry_and_reason(tmp_path: Path, text: str, reason: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(GeometryError) as err:
        load_collision_model(str(path))
    assert str(path) in str(err.value) and "primitives[0]" in str(err.value) and reason in str(err.value)


def test_missing_preset_is_named() -> None:
    with pytest.raises(GeometryError, match="no such preset or file.*fr3_hand"):
        load_collision_model("fr3_gripperless")


def test_user_tool_adds_primitives_in_the_flange_frame(hand: RobotModel) -> None:
    tooled = RobotModel(geometry=load_collision_model("fr3_flange", [
        {"type": "capsule", "name": "gripper", "a": [0, 0, 0], "b": [0, 0, 0.15], "radius": 0.05}]))
    q = hand.q_mid
    g = tooled.compute(q).geometry
    j = g.names.index("gripper")
    np.testing.assert_allclose(g.a[j], tooled.frame_position(q, "fr3_flange"), atol=1e-12)
    assert g.links[j] == "tool"


def test_robot_geometry_command_json(tmp_path: Path) -> None:
    out = tmp_path / "g.json"
    q = "0,-0.3,0,-2.2,0,2.0,0.785"
    subprocess.run([sys.executable, "-m", "hcbf.cli", "robot", "geometry", "--q", q, "--json", str(out)],
                   check=True, cwd=ROOT, timeout=60)
    doc = json.loads(out.read_text())
    assert doc["preset"] == "fr3_hand" and len(doc["q"]) == 7
    kinds = {p["type"] for p in doc["primitives"]}
    assert kinds == {"capsule"} and all({"a", "b", "radius", "link"} <= set(p) for p in doc["primitives"])
    assert {p["link"] for p in doc["primitives"]} >= {"fr3_link0", "fr3_hand"}
    bad = subprocess.run([sys.executable, "-m", "hcbf.cli", "robot", "coverage", "--preset", "nope"],
                         cwd=ROOT, timeout=60, capture_output=True, text=True)
    assert bad.returncode == 2 and "no such preset" in bad.stderr


def test_filter_keeps_box_and_finite_with_capsules(hand: RobotModel) -> None:
    rng = np.random.default_rng(3)
    filt = HierarchicalCBFFilter(7)
    for _ in range(30):
        q = hand.random_configuration(rng, margin=0.2)
        kin = hand.compute(q)
        p = kin.sphere_positions[rng.integers(0, 12, 3)] + rng.normal(0, 0.2, (3, 3))
        obs = SphereObstacles(p, rng.normal(0, 0.2, (3, 3)), np.full(3, 0.05), np.array([0, 1, 2]))
        lo, hi = hand.velocity_bounds(q)
        res = filt.solve_geometry(rng.normal(size=7), kin.geometry, obs, lo, hi)
        assert np.all(np.isfinite(res.qdot)) and np.all(res.qdot >= lo - 1e-9) and np.all(res.qdot <= hi + 1e-9)


def test_safety_service_config_rejects_a_bad_geometry_at_start_up(tmp_path: Path) -> None:
    """The service's config check names the file, entry and reason; nothing starts."""
    from services.safety.config import SafetyServiceConfig
    from shared.config import ConfigError, load_config

    bad = tmp_path / "cell_geometry.yaml"
    bad.write_text("primitives: [{type: capsule, link: fr3_link4, a: [0,0,0], b: [0,0,0], radius: 0.1}]\n")
    with pytest.raises((ConfigError, ValueError)) as err:
        load_config(SafetyServiceConfig, overrides=[f"geometry={bad}"], env={})
    assert str(bad) in str(err.value) and "degenerate" in str(err.value)
    with pytest.raises((ConfigError, ValueError), match="environment"):
        load_config(SafetyServiceConfig, overrides=['environment=[{"type": "plane", "normal": [0, 0, 0]}]'], env={})
