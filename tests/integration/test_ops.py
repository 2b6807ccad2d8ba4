"""hcbf soak, hcbf chaos and the rogue scenario against a whole secure stack (issue 11 item 7).

Short runs only (the documented long ones are in docs/deploy.md). Every run starts and tears
down its own Stack (and, for link cuts, its own network namespace) inside the command itself.
"""

from __future__ import annotations

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(240)
def test_chaos_short_run_keeps_every_invariant():
    from hcbf.ops.chaos import run_chaos

    result = run_chaos(25.0, seed=3, progress=lambda line: None)
    assert result["faults"] >= 4, result["fault_log"]
    assert set(result["by_kind"]) <= {"sigstop", "sigkill", "router_kill", "flood", "link_cut"}
    assert sum(result["by_kind"].values()) == result["faults"]
    assert result["invariant_violations"] == 0, result["violations"]
    if result["max_time_to_rest_ms"] is not None:
        assert result["max_time_to_rest_ms"] <= result["rest_bound_ms"]["max"]
    assert result["commands_seen"] > 0 and result["states_seen"] > 0


@pytest.mark.timeout(180)
def test_soak_short_run_reports_every_service(tmp_path):
    from hcbf.ops.soak import run_soak

    result = run_soak(6.0, progress=lambda line: None).to_json()
    names = {"perception", "controller", "safety", "robot_bridge"}
    assert set(result["services"]) == names | {"router"}
    for figures in result["services"].values():
        assert figures["rss_start_mb"] > 0 and figures["rss_end_mb"] > 0
    assert set(result["deadline_misses"]) == names
    assert all(isinstance(n, int) and n >= 0 for n in result["deadline_misses"].values())
    assert all(result["ticks"][n] > 0 for n in names), result["ticks"]
    assert result["exited"] == [] and all(c == 0 for c in result["exit_codes"].values()), result["exit_codes"]


@pytest.mark.timeout(240)
def test_rogue_with_perception_certificate_leaves_the_arm_on_its_filtered_path():
    """500 Hz qdot_safe(source="safety") + empty BodyParts for 3 s from a client holding the
    perception certificate, and a client with no certificate, against the running stack."""
    from hcbf.ops.rogue import run_rogue

    r = run_rogue(secure=True, attack=True)
    assert r["no_certificate_client"] == "refused"
    assert r["rogue_commands_seen"]["qdot_safe"] == 0, "the ACL let a rogue command reach a subscriber"
    # perception may put body_parts: the empty ones arrive, and safety sees two publishers
    assert r["safety_statuses"].get("stop", 0) > 0
    assert r["bridge_faults"] == [] and all(r["processes_alive"].values())
    # the arm follows the real safety's commands only (shaping lag: a few mrad; the rogue: 3 rad)
    assert r["on_filtered_path"], r
    assert abs(r["joint1_displacement_rad"]) < 0.5, r
    head = next(iter(r["d_min"].values()))  # priority 0 first
    assert head > 0.0, r["d_min"]
