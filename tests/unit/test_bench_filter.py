"""``hcbf bench filter``: every case names its mode; the non-default modes are extra cases."""

from __future__ import annotations

from hcbf.bench.filter import run
from services.safety.config import FilterSection
from services.safety.filter import MODES


def test_cases_name_their_mode_and_extra_modes_are_cases():
    default = FilterSection().mode
    others = [m for m in MODES if m != default]
    names = ["paper_active", *[f"paper_active:{m}" for m in others]]
    out = run(samples=4, seed=0, cases=names)
    got = {c["name"]: c for c in out["cases"]}
    assert set(got) == set(names)
    assert got["paper_active"]["mode"] == default
    for m in others:
        case = got[f"paper_active:{m}"]
        assert case["mode"] == m
        assert case["samples"] == 4 and case["max_us"] >= case["median_us"] > 0
        assert sum(case["stages"].values()) == 4 and "fast" not in case["stages"]  # every state is active
