"""Scenario files and built-in Table 2 scenarios: validation and start positions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

import hcbf
from shared.robot.model import RobotModel
from services.scenario import TABLE2, ScenarioError, builtin_scenario, load_scenario, parse_scenario

EXAMPLE = """
duration: 2.0
dt: 0.01
trajectory: {type: circle_xy, center: [0.45, 0.0, 0.45], radius: 0.1, period: 8.0}
obstacles:
  - {name: head, priority: 0, radius: 0.1,
     motion: {type: spring_damper, start: [0.7, 0.2, 0.5], k: 4.0, b: 0.1, vmax: 0.15}}
  - {name: hand, priority: 1, radius: 0.05,
     motion: {type: linear, start: [0.6, -0.3, 0.4], velocity: [0.0, 0.05, 0.0]}}
safety: {gamma: 1.0, beta: {1: 500}, performance_weight: 200, delta_max: {}}
"""


def test_issue_example_parses(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(EXAMPLE)
    sc = load_scenario(path)
    assert sc.duration == 2.0 and sc.dt == 0.01
    assert [o.name for o in sc.obstacles] == ["head", "hand"]
    cfg = sc.filter_config()
    assert cfg.gamma_default == 1.0 and cfg.beta[1] == 500 and cfg.performance_weight == 200
    assert sc.filter_config(mode="cbf").mode == "cbf"


def test_json_scenario(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(yaml.safe_load(EXAMPLE)))
    assert len(load_scenario(path).obstacles) == 2


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.update(dt=-1), "dt"),
        (lambda d: d.update(duration="long"), "duration"),
        (lambda d: d["obstacles"][0].update(radius=-0.1), "obstacles[0].radius"),
        (lambda d: d["obstacles"][1].update(priority=1.5), "obstacles[1].priority"),
        (lambda d: d["obstacles"][0]["motion"].update(k=-2), "obstacles[0].motion"),
        (lambda d: d["obstacles"][0]["motion"].update(type="teleport"), "obstacles[0].motion"),
        (lambda d: d["obstacles"][1]["motion"].update(velocity=[0, "x", 0]), "obstacles[1].motion"),
        (lambda d: d["trajectory"].update(radius=0), "trajectory"),
        (lambda d: d["safety"].update(beta={0: 10}), "safety"),
        (lambda d: d["safety"].update(performance_weight=-1), "safety"),
        (lambda d: d["safety"].update(bogus=1), "safety"),
        (lambda d: d.update(robot={"q0": [0, 0]}), "robot.q0"),
        (lambda d: d["obstacles"].append(dict(d["obstacles"][0])), "obstacles"),
    ],
)
def test_malformed_scenario_names_the_field(mutate, field):
    raw = yaml.safe_load(EXAMPLE)
    mutate(raw)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(raw)
    assert err.value.field == field, str(err.value)
    assert field in str(err.value)


def test_unparseable_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("duration: 2.0\nobstacles: [1,\n")
    with pytest.raises(ScenarioError, match="cannot parse") as err:
        load_scenario(path)
    assert f"{path}:3:1: " in str(err.value) and "<unicode string>" not in str(err.value)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text('{"duration": 2.0,\n "dt": }')
    with pytest.raises(ScenarioError, match=f"cannot parse {bad_json}:2:8: Expecting value"):
        load_scenario(bad_json)
    with pytest.raises(ScenarioError, match="neither a built-in"):
        load_scenario(tmp_path / "missing.yaml")


@pytest.mark.parametrize("name", list(TABLE2))
def test_builtin_follows_table2(name):
    model = RobotModel()
    params = TABLE2[name]
    for seed in range(5):
        sc = builtin_scenario(name, seed)
        assert [(o.name, o.priority) for o in sc.obstacles] == [("red", 0), ("blue", 1), ("green", 2)]
        kin = model.compute(sc.q0)
        for o in sc.obstacles:
            m = o.motion
            assert m["type"] == "spring_damper"
            assert (m["k"], m["b"], m["vmax"]) == (params["k"], params["b"], params["vmax"])
            start = np.array(m["start"])
            lo, hi = params["distance"]
            assert lo - 1e-9 <= np.linalg.norm(start - kin.ee_position) <= hi + 1e-9
            clearance = np.linalg.norm(kin.sphere_positions - start, axis=1) - kin.sphere_radii - o.radius
            assert clearance.min() > 0, "every obstacle starts clear of the robot"
        cfg = sc.filter_config()
        assert cfg.gamma_default == 1.0 and cfg.beta == {1: 500.0, 2: 250.0} and cfg.performance_weight == 200.0


def test_builtin_is_deterministic_in_seed():
    a, b, c = builtin_scenario("hard", 7), builtin_scenario("hard", 7), builtin_scenario("hard", 8)
    assert a.obstacles == b.obstacles
    assert a.obstacles != c.obstacles


# Unknown keys are errors at every level a scenario defines (issue 14, item 2); the old loader
# kept them in ``Scenario.extra`` (gone) and ran a scenario with the typo ``duraton`` for 20 s.
@pytest.mark.parametrize(
    "mutate, path, hint",
    [
        (lambda d: d.update(duraton=2.0), "duraton", "duration"),
        (lambda d: d.update(operator="extra fields are no longer kept"), "operator", None),
        (lambda d: d["obstacles"][0].update(raduis=0.1), "obstacles[0].raduis", "radius"),
        (lambda d: d["obstacles"][0]["motion"].update(vmaxx=0.2), "obstacles[0].motion.vmaxx", "vmax"),
        (lambda d: d["obstacles"][1]["motion"].update(velocty=[0, 0, 0]), "obstacles[1].motion.velocty", "velocity"),
        (lambda d: d["trajectory"].update(perod=8.0), "trajectory.perod", "period"),
        (lambda d: d.update(robot={"geometri": "fr3_hand"}), "robot.geometri", "geometry"),
        (lambda d: d.update(controller={"gian": 2.0}), "controller.gian", "gain"),
        (lambda d: d.update(perception={"rate_hz": 30, "latency": 0.1}), "perception.latency", "latency_s"),
        (lambda d: d.update(environment=[{"type": "plane", "normal": [0, 0, 1], "piont": [0, 0, 0]}]),
         "environment[0].piont", "point"),
        (lambda d: d.update(environment=[{"type": "box", "center": [1, 0, 0], "half_extents": [1, 1, 1],
                                          "axis": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}]),
         "environment[0].axis", "axes"),
    ],
)
def test_unknown_key_names_path_and_suggests(mutate, path, hint):
    raw = yaml.safe_load(EXAMPLE)
    mutate(raw)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(raw)
    assert err.value.field == path, str(err.value)
    assert f"unknown key '{path}'" in str(err.value)
    if hint:
        assert f"(did you mean '{hint}'?)" in str(err.value)
    else:
        assert "(known keys: " in str(err.value)


def test_unknown_key_in_file_names_the_file_and_sim_fails(tmp_path, monkeypatch, capsys):
    from hcbf.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "scenario.yaml").write_text(EXAMPLE.replace("duration: 2.0", "duraton: 2.0"))
    with pytest.raises(ScenarioError) as err:
        load_scenario("scenario.yaml")
    assert str(err.value) == "scenario.yaml:2: unknown key 'duraton' (did you mean 'duration'?)"
    assert main(["sim", "--scenario", "scenario.yaml"]) != 0
    assert "scenario.yaml:2: unknown key 'duraton' (did you mean 'duration'?)" in capsys.readouterr().err
    nested = EXAMPLE.replace("k: 4.0, b: 0.1", "k: 4.0, bb: 0.1")
    (tmp_path / "nested.yaml").write_text(nested)
    with pytest.raises(ScenarioError) as err:
        load_scenario("nested.yaml")
    assert str(err.value) == ("nested.yaml:7: unknown key 'obstacles[0].motion.bb' for motion type 'spring_damper' "
                              "(did you mean 'b'?)")


SHIPPED = Path(hcbf.__file__).parent / "scenarios"


@pytest.mark.parametrize("name", sorted(p.name for p in SHIPPED.glob("*.yaml")))
def test_shipped_scenario_files_load(name):
    assert load_scenario(SHIPPED / name).obstacles


@pytest.mark.parametrize("name", sorted(TABLE2))
def test_builtins_load_strictly(name):
    assert len(load_scenario(name, seed=3).obstacles) == 3


# Bad values name the file and the line (issue 14, item 2): the loader keeps PyYAML's node marks.
@pytest.mark.parametrize(
    "old, new, expected",
    [
        ("dt: 0.01", "dt: -1", "s.yaml:3: invalid value for 'dt': must be > 0 s, got -1.0"),
        ("radius: 0.05", "radius: -0.05", "s.yaml:8: invalid value for 'obstacles[1].radius': must be >= 0 m, got -0.05"),
        ("priority: 1,", "priority: 16,", "s.yaml:8: invalid value for 'obstacles[1].priority': must be in [0, 15], got 16"),
        ("priority: 1,", "priority: one,", "s.yaml:8: key 'obstacles[1].priority' expects int, got str 'one'"),
    ],
)
def test_bad_value_names_file_and_line(tmp_path, monkeypatch, old, new, expected):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.yaml").write_text(EXAMPLE.replace(old, new))
    with pytest.raises(ScenarioError) as err:
        load_scenario("s.yaml")
    assert str(err.value) == expected


def test_overrides_apply_on_top_and_are_checked(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(EXAMPLE)
    sc = load_scenario(path, overrides=["duration=5", "perception.rate_hz=30"])
    assert sc.duration == 5.0 and sc.perception["rate_hz"] == 30.0 and sc.dt == 0.01
    assert load_scenario("hard", seed=1, overrides=["duration=3"]).duration == 3.0
    with pytest.raises(ScenarioError) as err:
        load_scenario(path, overrides=["duration=-2"])
    assert str(err.value) == "--set duration=-2: invalid value for 'duration': must be > 0 s, got -2.0"
    with pytest.raises(ScenarioError, match=r"unknown key 'duraton' \(did you mean 'duration'\?\)"):
        load_scenario(path, overrides=["duraton=5"])


def test_sim_set_and_print_config(tmp_path, capsys):
    from hcbf.cli import main

    path = tmp_path / "s.yaml"
    path.write_text(EXAMPLE)
    assert main(["sim", "--scenario", str(path), "--set", "duration=1.5", "--print-config"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["duration"] == 1.5 and [o["name"] for o in printed["obstacles"]] == ["head", "hand"]
    again = tmp_path / "again.yaml"
    again.write_text(yaml.safe_dump(printed))
    assert load_scenario(again).to_dict() == load_scenario(path, overrides=["duration=1.5"]).to_dict()
    assert main(["sim", "--scenario", str(path), "--set", "perception.margin=sometimes"]) == 2
    assert "--set perception.margin=sometimes: key 'perception.margin' expects" in capsys.readouterr().err
