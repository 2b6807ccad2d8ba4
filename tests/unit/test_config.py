"""shared.config: defaults < file < environment < --set, with strict validation."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from typing import Literal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.config import (
    BusConfig,
    ConfigError,
    add_config_arguments,
    config_from_args,
    config_to_dict,
    dump_config,
    load_config,
)

from shared.config_fields import bounded, check_bounds

pytestmark = pytest.mark.timeout(30)


@dataclass
class Limits:
    gamma: float = 1.0
    betas: list[float] = field(default_factory=lambda: [250.0, 500.0])

    def validate(self) -> None:
        if self.gamma <= 0:
            raise ValueError(f"gamma must be > 0, got {self.gamma}")


@dataclass
class Sphere:
    name: str
    radius: float = 0.1


@dataclass
class ServiceConfig:
    name: str = "safety"
    rate_hz: float = 60.0
    debug: bool = False
    log_level: Literal["debug", "info", "warning"] = "info"
    tags: dict[str, str] = field(default_factory=dict)
    timeout_ms: int | None = None
    bus: BusConfig = field(default_factory=BusConfig)
    limits: Limits = field(default_factory=lambda: Limits(gamma=2.0))
    spheres: list[Sphere] = field(default_factory=list)


def load(**kwargs):
    kwargs.setdefault("env", {})
    return load_config(ServiceConfig, **kwargs)


def write(tmp_path, text: str, name: str = "cfg.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


# ---- layers ------------------------------------------------------------------------------


def test_defaults():
    cfg = load()
    assert cfg == ServiceConfig()
    assert cfg.bus.connect == ["tcp/127.0.0.1:7447"]
    assert cfg.bus.mode == "client" and cfg.bus.lease_ms == 1000 and cfg.bus.connect_timeout_ms == -1
    assert cfg.limits.gamma == 2.0  # a nested default_factory with non-default values is kept


def test_bus_config_defaults_are_valid():
    cfg = load_config(BusConfig, env={})
    assert cfg == BusConfig()
    cfg.validate()


def test_file_override_yaml(tmp_path):
    path = write(
        tmp_path,
        """
        rate_hz: 100
        bus:
          cell: cell7
          connect: [tcp/127.0.0.1:9000]
        limits:
          betas: [1, 2.5]
        spheres:
          - {name: hand, radius: 0.05}
          - {name: head}
        """.replace("\n        ", "\n"),
    )
    cfg = load(path=path)
    assert cfg.rate_hz == 100.0 and isinstance(cfg.rate_hz, float)
    assert cfg.bus.cell == "cell7" and cfg.bus.connect == ["tcp/127.0.0.1:9000"]
    assert cfg.bus.lease_ms == 1000  # untouched fields keep their defaults
    assert cfg.limits.betas == [1.0, 2.5] and cfg.limits.gamma == 2.0
    assert cfg.spheres == [Sphere("hand", 0.05), Sphere("head", 0.1)]


def test_file_override_json(tmp_path):
    path = write(tmp_path, json.dumps({"debug": True, "bus": {"mode": "peer"}}), "cfg.json")
    cfg = load(path=path)
    assert cfg.debug is True and cfg.bus.mode == "peer"


def test_empty_file_is_defaults(tmp_path):
    assert load(path=write(tmp_path, "")) == ServiceConfig()
    assert load(path=write(tmp_path, "bus:\n  # cell: x\n")) == ServiceConfig()


def test_env_override_nested_and_case_insensitive():
    env = {
        "HCBF_BUS__CONNECT": '["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]',
        "hcbf_bus__lease_ms": "250",
        "HCBF_RATE_HZ": "30.5",
        "HCBF_Debug": "true",
        "HCBF_LIMITS__GAMMA": "1e-3",  # YAML 1.1 reads this as a string: still a float
        "PATH": "/usr/bin",
    }
    cfg = load(env=env)
    assert cfg.bus.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert cfg.bus.lease_ms == 250
    assert cfg.rate_hz == 30.5
    assert cfg.debug is True
    assert cfg.limits.gamma == pytest.approx(1e-3)


def test_env_text_values_for_strings_and_lists():
    env = {"HCBF_BUS__CELL": "007", "HCBF_NAME": "yes", "HCBF_BUS__CONNECT": "tcp/10.0.0.9:7447"}
    cfg = load(env=env)
    assert cfg.bus.cell == "007"  # not the int 7
    assert cfg.name == "yes"  # not the bool True
    assert cfg.bus.connect == ["tcp/10.0.0.9:7447"]  # a single item becomes a list


def test_env_whole_section_as_yaml():
    cfg = load(env={"HCBF_BUS": "{mode: peer, cell: c2}", "HCBF_BUS__CELL": "c3"})
    assert cfg.bus.mode == "peer"
    assert cfg.bus.cell == "c3"  # the more specific variable wins


def test_env_of_other_services_is_ignored():
    cfg = load(env={"HCBF_CONTROLLER__GAIN": "3", "HCBF_CONFIG": "x.yaml"})
    assert cfg == ServiceConfig()


def test_env_prefix_is_configurable():
    cfg = load_config(ServiceConfig, env={"X_RATE_HZ": "5", "HCBF_RATE_HZ": "7"}, env_prefix="X_")
    assert cfg.rate_hz == 5.0


def test_set_override():
    cfg = load(
        overrides=[
            "bus.connect=[tcp/127.0.0.1:7000]",
            "limits.gamma=0.5",
            "log_level=debug",
            "tags={site: lab}",
            "timeout_ms=20",
        ]
    )
    assert cfg.bus.connect == ["tcp/127.0.0.1:7000"]
    assert cfg.limits.gamma == 0.5
    assert cfg.log_level == "debug"
    assert cfg.tags == {"site": "lab"}
    assert cfg.timeout_ms == 20


def test_optional_accepts_null():
    assert load(overrides=["timeout_ms=null"]).timeout_ms is None
    assert load(overrides=["timeout_ms=~"]).timeout_ms is None


def test_precedence_file_env_cli(tmp_path):
    path = write(tmp_path, "rate_hz: 10\nbus: {cell: fromfile, lease_ms: 300, mode: peer}\n")
    env = {"HCBF_RATE_HZ": "20", "HCBF_BUS__LEASE_MS": "400"}
    assert load(path=path).rate_hz == 10.0
    cfg = load(path=path, env=env)
    assert cfg.rate_hz == 20.0 and cfg.bus.lease_ms == 400
    cfg = load(path=path, env=env, overrides=["rate_hz=30", "bus.lease_ms=500"])
    assert cfg.rate_hz == 30.0 and cfg.bus.lease_ms == 500
    # sections merge across layers instead of replacing each other
    assert cfg.bus.cell == "fromfile" and cfg.bus.mode == "peer"


def test_later_set_wins():
    assert load(overrides=["rate_hz=1", "rate_hz=2"]).rate_hz == 2.0


# ---- errors ------------------------------------------------------------------------------


def test_unknown_key_in_file_names_dotted_path(tmp_path):
    path = write(tmp_path, "bus:\n  conect: [tcp/127.0.0.1:7447]\n", "x.yaml")
    with pytest.raises(ConfigError) as info:
        load(path=path)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.field == "bus.conect"
    # the file and the line of the key come first, as a compiler's errors do
    assert err.where == f"{path}:2"
    assert str(err) == f"{path}:2: unknown config key 'bus.conect' (did you mean 'connect'?)"


def test_unknown_key_in_env_and_cli():
    with pytest.raises(ConfigError) as info:
        load(env={"HCBF_BUS__CONECT": "[]"})
    assert info.value.field == "bus.conect"
    assert "HCBF_BUS__CONECT" in str(info.value) and "'connect'" in str(info.value)

    with pytest.raises(ConfigError) as info:
        load(overrides=["limits.gama=1"])
    assert info.value.field == "limits.gama" and "did you mean 'gamma'" in str(info.value)

    with pytest.raises(ConfigError) as info:
        load(overrides=["nonsense=1"])
    assert info.value.field == "nonsense" and "known keys" in str(info.value)


def test_unknown_key_in_list_of_sections(tmp_path):
    with pytest.raises(ConfigError) as info:
        load(path=write(tmp_path, "spheres: [{name: a, radios: 1}]\n"))
    assert info.value.field == "spheres[0].radios"


def test_bad_override_syntax():
    with pytest.raises(ConfigError, match="expected --set section.field=value"):
        load(overrides=["bus.connect"])


@pytest.mark.parametrize(
    "override, field_, expected",
    [
        ("rate_hz=fast", "rate_hz", "float"),
        ("bus.lease_ms=abc", "bus.lease_ms", "int"),
        ("bus.lease_ms=1.5", "bus.lease_ms", "int"),
        ("debug=maybe", "debug", "bool"),
        ("bus.connect={a: 1}", "bus.connect", "list[str]"),
        ("bus.connect=[1, 2]", "bus.connect[0]", "str"),
        ("limits.betas=[1, x]", "limits.betas[1]", "float"),
        ("timeout_ms=soon", "timeout_ms", "int | null"),
        ("bus=3", "bus", "mapping (BusConfig)"),
    ],
)
def test_wrong_type(override, field_, expected):
    with pytest.raises(ConfigError) as info:
        load(overrides=[override])
    assert info.value.field == field_
    assert f"expects {expected}," in str(info.value)
    assert f"--set {override}" in str(info.value)


def test_wrong_type_in_file_is_not_coerced(tmp_path):
    with pytest.raises(ConfigError) as info:
        load(path=write(tmp_path, "bus: {lease_ms: '1000'}\n"))
    assert info.value.field == "bus.lease_ms" and "expects int, got str '1000'" in str(info.value)
    with pytest.raises(ConfigError) as info:
        load(path=write(tmp_path, "debug: 1\n"))
    assert info.value.field == "debug"


def test_validate_range_error():
    with pytest.raises(ConfigError) as info:
        load(overrides=["limits.gamma=-1"])
    assert info.value.field == "limits"
    assert "gamma must be > 0" in str(info.value)

    with pytest.raises(ConfigError) as info:
        load(env={"HCBF_BUS__LEASE_MS": "10"})
    assert info.value.field == "bus.lease_ms"
    assert str(info.value) == (
        "environment variable HCBF_BUS__LEASE_MS: invalid config value for 'bus.lease_ms': "
        "must be in [100, 600000] ms, got 10"
    )


@pytest.mark.parametrize(
    "override, field_",
    [
        ("bus.connect=[]", "bus.connect"),
        ("bus.connect=[127.0.0.1:7447]", "bus.connect"),
        ("bus.listen=[tcp/127.0.0.1:0]", "bus.listen"),  # clients do not listen
        ("bus.cell=a/b", "bus.cell"),
        ("bus.cell=cell*", "bus.cell"),
        ("bus.connect_timeout_ms=-2", "bus.connect_timeout_ms"),
        ("bus.reconnect_max_ms=0", "bus.reconnect_max_ms"),
    ],
)
def test_bus_validation(override, field_):
    with pytest.raises(ConfigError) as info:
        load(overrides=[override])
    assert info.value.field == field_


def test_literal_check():
    with pytest.raises(ConfigError) as info:
        load(overrides=["log_level=verbose"])
    assert info.value.field == "log_level"
    assert "'debug' | 'info' | 'warning'" in str(info.value)
    with pytest.raises(ConfigError) as info:
        load(env={"HCBF_BUS__MODE": "router"})
    assert info.value.field == "bus.mode" and "'client' | 'peer'" in str(info.value)
    assert load(overrides=["bus.mode=peer"]).bus.mode == "peer"


def test_missing_required_field_in_list(tmp_path):
    with pytest.raises(ConfigError) as info:
        load(path=write(tmp_path, "spheres: [{radius: 1}]\n"))
    assert info.value.field == "spheres[0].name"


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config file"):
        load(path=tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="cannot parse config file") as info:
        load(path=write(tmp_path, "bus: [unclosed\n"))
    # the file, line and column (PyYAML alone says "<unicode string>" for text it was given)
    assert "<unicode string>" not in str(info.value) and f"{tmp_path / 'cfg.yaml'}:2:1: " in str(info.value)
    with pytest.raises(ConfigError, match="mapping at the top level"):
        load(path=write(tmp_path, "- 1\n- 2\n"))


def test_not_a_dataclass():
    with pytest.raises(TypeError):
        load_config(dict, env={})


# ---- printing and argparse ---------------------------------------------------------------


def test_dump_config_round_trip(tmp_path):
    cfg = load(overrides=["bus.cell=c9", "spheres=[{name: hand}]", "tags={a: b}"])
    text = dump_config(cfg)
    assert "cell: c9" in text
    assert config_to_dict(cfg)["bus"]["connect"] == ["tcp/127.0.0.1:7447"]
    again = load(path=write(tmp_path, text))
    assert again == cfg


def test_argparse_glue(tmp_path):
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    path = write(tmp_path, "rate_hz: 5\n")
    args = parser.parse_args(["--config", str(path), "--set", "bus.cell=c1", "--set", "debug=on"])
    cfg = config_from_args(ServiceConfig, args, env={})
    assert cfg.rate_hz == 5.0 and cfg.bus.cell == "c1" and cfg.debug is True
    assert parser.parse_args([]).print_config is False


@settings(max_examples=50, deadline=None)
@given(
    cell=st.from_regex(r"[A-Za-z0-9_-]{1,20}", fullmatch=True),
    lease=st.integers(100, 600_000),
    gamma=st.floats(1e-6, 1e6, allow_nan=False),
)
def test_values_survive_text_round_trip(cell, lease, gamma):
    cfg = load(overrides=[f"bus.cell={cell}", f"bus.lease_ms={lease}", f"limits.gamma={gamma!r}"])
    assert (cfg.bus.cell, cfg.bus.lease_ms, cfg.limits.gamma) == (cell, lease, gamma)
    env = {"HCBF_BUS__CELL": cell, "HCBF_BUS__LEASE_MS": str(lease), "HCBF_LIMITS__GAMMA": repr(gamma)}
    assert load(env=env) == cfg


# ---- ranges declared beside the field (shared.config_fields) ------------------------------


@dataclass
class Timing:
    period_s: float = bounded(0.5, gt=0.0, le=10.0, unit="s")
    retries: int = bounded(3, ge=1)
    weights: dict[int, float] = bounded(default_factory=lambda: {1: 2.0}, gt=0.0)
    mode: str = bounded("fast", choices=("fast", "slow"))
    horizon_s: float | None = bounded(None, ge=0.0)


@dataclass
class TimedConfig:
    timing: Timing = field(default_factory=Timing)
    bus: BusConfig = field(default_factory=BusConfig)


def test_bounds_name_file_line_key_and_value(tmp_path):
    path = write(tmp_path, "bus:\n  cell: c1\ntiming:\n  retries: 2\n  period_s: -1\n")
    with pytest.raises(ConfigError) as info:
        load_config(TimedConfig, path=path, env={})
    assert info.value.field == "timing.period_s" and info.value.where == f"{path}:5"
    assert str(info.value) == f"{path}:5: invalid config value for 'timing.period_s': must be in (0, 10] s, got -1.0"


@pytest.mark.parametrize(
    "override, field_, text",
    [
        ("timing.retries=0", "timing.retries", "must be >= 1, got 0"),
        ("timing.weights={1: 2, 3: -1}", "timing.weights[3]", "must be > 0, got -1.0"),
        ("timing.mode=medium", "timing.mode", "must be one of 'fast', 'slow', got 'medium'"),
        ("timing.horizon_s=-0.1", "timing.horizon_s", "must be >= 0, got -0.1"),
        ("timing.period_s=.nan", "timing.period_s", "must be a finite number in (0, 10] s, got nan"),
    ],
)
def test_bounds_in_overrides(override, field_, text):
    with pytest.raises(ConfigError) as info:
        load_config(TimedConfig, overrides=[override], env={})
    assert info.value.field == field_ and info.value.where == f"--set {override}"
    assert str(info.value).endswith(text), str(info.value)


def test_bounds_pass_and_none_is_unset():
    cfg = load_config(TimedConfig, overrides=["timing.horizon_s=null", "timing.period_s=10"], env={})
    assert cfg.timing.horizon_s is None and cfg.timing.period_s == 10.0


def test_check_bounds_for_dataclasses_built_by_hand():
    check_bounds(Timing())
    with pytest.raises(ValueError, match=r"^t\.retries must be a whole number >= 1, got 1\.5$"):
        check_bounds(Timing(retries=1.5), "t.")
    with pytest.raises(ValueError, match="period_s must be a number"):
        check_bounds(Timing(period_s="soon"))
    with pytest.raises(ConfigError, match="lease_ms"):
        BusConfig(lease_ms=5).validate()  # shared.bus validates a BusConfig built by hand


def test_cross_field_error_names_where_the_value_came_from(tmp_path):
    path = write(tmp_path, "limits:\n  gamma: -1\n")
    with pytest.raises(ConfigError) as info:
        load(path=path)
    # a ValueError from validate() is about the section: its line
    assert info.value.where == f"{path}:1" and "gamma must be > 0" in str(info.value)
