"""``hcbf.eval.config.load_config``: unknown keys rejected in every section (issue 14, item 2)."""

from __future__ import annotations

import json

import pytest
import yaml

from hcbf.eval.config import DEFAULTS, check_config, load_config


def _write(tmp_path, data, name="cfg.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if name.endswith(".yaml") else json.dumps(data))
    return path


@pytest.mark.parametrize(
    "data, message",
    [
        ({"tabel3": {"seeds": 1}}, "unknown section 'tabel3' (did you mean 'table3'?)"),
        ({"table3": {"sedes": 1}}, "unknown key 'table3.sedes' (did you mean 'seeds'?)"),
        ({"human": {"arm_rech": 0.7}}, "unknown key 'human.arm_rech' (did you mean 'arm_reach'?)"),
        ({"fig11": {"spring": {"kk": 1.0}}}, "unknown key 'fig11.spring.kk' (did you mean 'k'?)"),
        ({"fig11": {"obstacles": {"blue": {"prority": 1}}}},
         "unknown key 'fig11.obstacles.blue.prority' (did you mean 'priority'?)"),
        ({"scenarios": {"setups": {"mine": {"geometri": "paper"}}}},
         "unknown key 'scenarios.setups.mine.geometri' (did you mean 'geometry'?)"),
        ({"fidelity": {"two_heads": {"priorites": {}}}},
         "unknown key 'fidelity.two_heads.priorites' (did you mean 'priorities'?)"),
    ],
)
def test_unknown_nested_key_names_file_path_and_suggestion(tmp_path, data, message):
    path = _write(tmp_path, data)
    with pytest.raises(ValueError) as err:
        load_config(path)
    # safe_dump writes one key per line here: the bad key's depth is its line
    line = message.split("'")[1].count(".") + 1
    assert str(err.value) == f"{path}:{line}: {message}"
    json_path = _write(tmp_path, data, "cfg.json")
    with pytest.raises(ValueError) as err:
        load_config(json_path)
    assert str(err.value) == f"{json_path}: {message}"  # JSON: no lines


def test_overrides_are_checked_too():
    with pytest.raises(ValueError, match=r"unknown key 'table3.sedes' \(did you mean 'seeds'\?\)"):
        load_config(overrides={"table3": {"sedes": 2}})


def test_override_semantics_kept(tmp_path):
    path = _write(tmp_path, {
        "table3": {"seeds": 2, "safety": {"gamma": 2.0, "delta_max": {1: 0.1}},  # open: params checks it
                   "trajectory": {"period": 6.0}, "radii": {"red": 0.2},
                   "geometry": "fr3_hand", "perception": {"rate_hz": 30.0}},  # optional table3 keys
        "report": {"note": "a note"},
        "fig11": {"obstacles": {"blue": {"priority": 1, "radius": 0.1, "start": [0, 0, 0], "velocity": [0, 0, 0]}},
                  "panels": {"new": {"beta": 1.0}}},
        "scenarios": {"setups": {"mine": {"geometry": "paper", "epsilon": 0.0, "perception": {"noise_m": 0.01}}}},
    }, name="cfg.json")
    cfg = load_config(path, overrides={"table3": {"seeds": 3}})
    assert cfg["table3"]["seeds"] == 3  # overrides win over the file
    assert cfg["table3"]["safety"]["gamma"] == 2.0 and cfg["table3"]["safety"]["performance_weight"] == 200.0
    assert cfg["table3"]["trajectory"] == {**DEFAULTS["table3"]["trajectory"], "period": 6.0}  # deep merge
    assert cfg["table3"]["scenarios"] == DEFAULTS["table3"]["scenarios"]
    assert "blue" in cfg["fig11"]["obstacles"] and "red" in cfg["fig11"]["obstacles"]


def test_defaults_pass_their_own_check():
    check_config(DEFAULTS)
    assert load_config() == DEFAULTS


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("table3:\n  seeds: 2\n  methods: [cbf,\n")
    with pytest.raises(ValueError) as err:
        load_config(path)
    assert str(err.value).startswith(f"{path}:4:1: ") and "<unicode string>" not in str(err.value)


def test_a_section_whose_type_changes_is_replaced_not_merged(tmp_path):
    # the default Table 3 task is a circle (center, radius, period); a square has none of them
    cfg = load_config(_write(tmp_path, {"table3": {"trajectory": {"type": "square", "size": 0.2}}}))
    assert cfg["table3"]["trajectory"] == {"type": "square", "size": 0.2}
    cfg = load_config(overrides={"timeseries": {"trajectory": {"type": "circle_xy"}}})
    assert cfg["timeseries"]["trajectory"] == {"type": "circle_xy"}  # was pick_place
    # the same type (or none) still merges key by key
    same = load_config(overrides={"table3": {"trajectory": {"type": "circle_xy", "radius": 0.2}}})
    assert same["table3"]["trajectory"] == {**DEFAULTS["table3"]["trajectory"], "radius": 0.2}
    # the task builds: the old merge handed the square the circle's radius, which it rejects
    from services.controller.trajectories import trajectory_from_config

    trajectory_from_config(load_config(overrides={"table3": {"trajectory": {"type": "square"}}})["table3"]["trajectory"])


@pytest.mark.parametrize(
    "text, message",
    [
        ("table3:\n  seeds: 0\n", ":2: invalid value for 'table3.seeds': must be >= 1, got 0"),
        ("table3:\n  dt: -0.01\n", ":2: invalid value for 'table3.dt': must be > 0 s, got -0.01"),
        ("table3:\n  methods: [cbf, qp]\n", ":2: invalid value for 'table3.methods[1]': "
         "must be one of 'cbf', 'hcbf', 'lexicographic', got 'qp'"),
        ("jobs: two\n", ":1: key 'jobs' expects int, got str 'two'"),
        ("fig11:\n  obstacles:\n    blue: {priority: -1, radius: 0.1, start: [0, 0, 0]}\n",
         ":3: invalid value for 'fig11.obstacles.blue.priority': must be >= 0, got -1"),
    ],
)
def test_bad_value_names_file_line_key_and_value(tmp_path, text, message):
    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        load_config(path)
    assert str(err.value) == f"{path}{message}"


def test_set_items_merge_last_and_name_themselves(tmp_path):
    path = _write(tmp_path, {"table3": {"seeds": 2, "safety": {"gamma": 2.0}}})
    cfg = load_config(path, {"table3": {"seeds": 3}}, ["table3.seeds=4", "table3.safety.epsilon=0.02"])
    assert cfg["table3"]["seeds"] == 4
    assert cfg["table3"]["safety"] == {**DEFAULTS["table3"]["safety"], "gamma": 2.0, "epsilon": 0.02}
    with pytest.raises(ValueError) as err:
        load_config(sets=["table3.sedes=4"])
    assert str(err.value) == "--set table3.sedes=4: unknown key 'table3.sedes' (did you mean 'seeds'?)"


def test_eval_print_config(capsys):
    from hcbf.cli import main

    assert main(["eval", "table3", "--seeds", "3", "--set", "table3.dt=0.02", "--print-config"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["table3"]["seeds"] == 3 and printed["table3"]["dt"] == 0.02
    assert printed["fig11"] == DEFAULTS["fig11"]
    assert main(["eval", "table3", "--set", "table3.dt=-1", "--print-config"]) == 2
    assert "--set table3.dt=-1: invalid value for 'table3.dt': must be > 0 s" in capsys.readouterr().err
