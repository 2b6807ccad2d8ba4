"""The distributed stack gives the same qualitative Table 3 result as the in-process runs.

A short ``hard`` run (seed 0) of the four services through a loopback router, watched by the
read-only ``StackMonitor``, against ``hcbf.sim.run_simulation`` of the same scenario: in both,
the spheres reach the arm and red (priority 0) is never violated. Both run the paper's set-up
(``paper`` spheres, epsilon 0, velocity-level barrier: the safety service is told so with
overrides), because that is what Table 3 claims; with the services' ``fr3_hand`` default the Table 2 spheres, placed clear of
the paper's spheres and chasing the flange inside the hand capsule, start overlapping the hand on
some seeds (docs/geometry.md). Numbers differ (real time, 1 kHz bridge, message passing), so only
the qualitative outcome is compared.
"""

from __future__ import annotations

import time

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(180)]

DURATION = 12.0


def test_stack_and_in_process_agree_on_hard_seed0(tmp_path):
    from hcbf.sim import VIOLATION_TOLERANCE, run_simulation
    from hcbf.stack import Stack, StackMonitor
    from shared.bus import Bus
    from services.scenario import builtin_scenario

    paper = {"safety": ["geometry=paper", "filter.epsilon=0.0", "filter.acceleration_aware={}"]}
    with Stack("hard", seed=0, overrides=paper, cell="evalstack", workdir=tmp_path / "run") as stack:
        with Bus(stack.bus_config()) as bus:
            monitor = StackMonitor(bus, stack.cell, geometry="paper")
            try:
                deadline = time.monotonic() + 30
                while monitor.last_status is None and time.monotonic() < deadline:
                    time.sleep(0.05)
                assert monitor.last_status is not None, "no safety status from the stack"
                time.sleep(DURATION)
                d_stack = dict(monitor.d_min)
                seen = (dict(monitor.statuses), dict(monitor.stop_reasons))
            finally:
                monitor.close()
    res = run_simulation(builtin_scenario("hard", 0), "hcbf", seed=0, duration=DURATION)
    d_sim = {o["name"]: o["d_min"] for o in res.obstacles}
    assert set(d_stack) == set(d_sim) == {"red", "blue", "green"}, (d_stack, d_sim)
    for d in (d_stack, d_sim):
        # the strict level holds in both (the statuses and stop reasons say why if not)
        assert d["red"] > -VIOLATION_TOLERANCE, (d, seen)
        assert min(d.values()) < 0.05, d  # and the spheres did reach the arm (not a vacuous check)
    print(f"\nstack d_min {d_stack}\nsim   d_min {d_sim}\nstack statuses {seen}")
