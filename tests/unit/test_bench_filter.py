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


def test_case_reports_overhead_allocations_and_stage_times():
    out = run(samples=6, seed=1, cases=["paper", "paper_active"])
    assert [c["name"] for c in out["cases"]] == ["paper", "paper_active"]
    for case in out["cases"]:
        assert case["mode"] == FilterSection().mode
        assert case["max_us"] >= case["p99_us"] >= case["median_us"] > 0
        # the step's time outside ProxSuite: positive, never more than the slowest call
        assert 0 < case["python_overhead_us"] <= case["max_us"]
        # tracemalloc: nothing kept per call beyond noise (no growth), a bounded transient peak
        assert isinstance(case["alloc_bytes_per_call"], float) and abs(case["alloc_bytes_per_call"]) < 1024
        assert isinstance(case["alloc_peak_bytes"], int) and 0 < case["alloc_peak_bytes"] < 10_000_000
        assert set(case["stage_us"]) == set(case["stages"])
        for stage in case["stage_us"].values():
            assert set(stage) == {"median", "p99", "python_overhead", "proxsuite_iterations"}
            assert stage["p99"] >= stage["median"] > 0 and 0 < stage["python_overhead"] <= stage["p99"]
        if "fast" in case["stage_us"]:  # no QP on the fast path: all of it is overhead
            assert case["stage_us"]["fast"]["python_overhead"] == case["stage_us"]["fast"]["median"]
            assert case["stage_us"]["fast"]["proxsuite_iterations"] == 0
        its = case["proxsuite_iterations"]
        assert its["p99"] >= its["median"] >= 0 and its["mean"] >= 0
        qps = case["qps"]
        assert qps["p99"] >= 0 and 0.0 <= qps["guessed_fraction"] <= 1.0 and 0.0 <= qps["dual_fraction"] <= 1.0
        assert qps["guessed_fraction"] + qps["dual_fraction"] <= 1.0 + 1e-12
        if case["name"] == "paper_active":  # a QP every call: ProxSuite's or a guessed set's
            assert qps["mean"] >= 1 and (its["mean"] > 0 or qps["guessed_fraction"] + qps["dual_fraction"] > 0)
