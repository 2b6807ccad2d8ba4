"""``hcbf bench pipeline``: the JSON it reports (figures are benchmark output, never asserted)."""

from __future__ import annotations

import math

import pytest

from hcbf.bench.pipeline import run

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


@pytest.mark.parametrize("secure", [True, False])
def test_pipeline_bench_reports_secure_latency_hops_and_cpu(secure, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))  # certificates for this test only
    result = run(duration=2.0, warmup=1.0, secure=secure)
    assert result["secure"] is secure
    lat = result["latency_ms"]
    assert lat["samples"] > 0 and result["startup_s"] > 0
    assert 0 < lat["median"] <= lat["p99"] <= lat["max"]
    hops = result["hops_ms"]
    assert set(hops) == {"parts_to_command", "command_to_arrival"}
    assert all(h["samples"] == lat["samples"] for h in hops.values())
    assert {"robot_bridge", "safety", "controller", "perception", "router", "bench"} <= set(result["cpu_pct"])
    assert all(v >= 0 for v in result["cpu_pct"].values())
    assert not math.isnan(result["load_avg"]["start"])
    # The rates come from their own window, before the latency window (qdot_safe only).
    assert result["rate_window_s"] > 0
    assert all(result["rates_hz"].get(k, 0) > 0 for k in ("robot_state", "qdot_safe", "qdot_perf", "body_parts"))
    assert all(code == 0 for code in (c["exit_code"] for c in result["services"].values()))
