"""One builder of the filter's parameters: service, scenario and experiments agree."""

from __future__ import annotations

import dataclasses

import pytest

from services.safety.config import FilterSection
from services.safety.filter import FilterConfig
from services.safety.params import PAPER_SAFETY, filter_config
from services.scenario import builtin_scenario, parse_scenario


def test_same_defaults_everywhere() -> None:
    service = FilterSection().to_filter_config()
    scenario = parse_scenario({"duration": 1.0}).filter_config()
    assert service.epsilon == scenario.epsilon == FilterConfig().epsilon == 0.02
    assert dataclasses.asdict(service) == dataclasses.asdict(scenario)


def test_same_section_same_config() -> None:
    section = {"gamma": {0: 2.0, 1: 1.5}, "beta": {1: 400, 2: 100}, "delta_max": {2: 0.6}, "epsilon": 0.01}
    a = parse_scenario({"duration": 1.0, "safety": section}).filter_config()
    b = filter_config(section)
    assert dataclasses.asdict(a) == dataclasses.asdict(b)
    assert a.gamma == {0: 2.0, 1: 1.5} and a.delta_max == {2: 0.6}


def test_paper_experiments_keep_their_values() -> None:
    cfg = builtin_scenario("hard", 0).filter_config()
    assert cfg.epsilon == PAPER_SAFETY["epsilon"] == 0.0
    assert cfg.beta == {1: 500.0, 2: 250.0} and cfg.performance_weight == 200.0
    assert builtin_scenario("easy", 0).geometry == "paper"
    assert parse_scenario({"duration": 1.0}).geometry == "fr3_hand"


@pytest.mark.parametrize("section, what", [
    ({"beta": {"1.5": 5}}, "level"), ({"beta": {1: True}}, "level"), ({"gama": 1.0}, "unknown key"),
    ({"gamma": "fast"}, "gamma"), ({"epsilon": -0.1}, "epsilon"),
])
def test_bad_sections_are_named(section, what) -> None:
    with pytest.raises(ValueError, match=what):
        filter_config(section)
