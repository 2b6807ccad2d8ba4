"""The distributed stack gives the same qualitative Table 3 result as the in-process runs.

A short ``hard`` run (seed 1) of the four services through a loopback router, watched by the
read-only ``StackMonitor``, against ``hcbf.sim.run_simulation`` of the same scenario with the
services' geometry and margin (``fr3_hand``, epsilon 0.02: what ``hcbf up`` runs): in both, the
spheres reach the arm and red (priority 0) keeps clear of the real robot's surface. Numbers differ
(real time, 1 kHz bridge, message passing), so only the qualitative outcome is compared.

Seed 1, not 0: with ``fr3_hand`` the Table 2 spheres (placed clear of the paper's spheres, and
chasing the flange, which lies inside the hand capsule) start overlapping the hand on seed 0 and
pin the arm against its base (docs/geometry.md); that is the scenario, not a stack defect.
"""

from __future__ import annotations

import time

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(180)]

DURATION = 12.0


def test_stack_and_in_process_agree_on_hard_seed1(tmp_path):
    from hcbf.sim import VIOLATION_TOLERANCE, run_simulation
    from hcbf.stack import Stack, StackMonitor
    from shared.bus import Bus
    from shared.robot.model import RobotModel
    from shared.scenario import builtin_scenario

    with Stack("hard", seed=1, cell="evalstack", workdir=tmp_path / "run") as stack:
        with Bus(stack.bus_config()) as bus:
            monitor = StackMonitor(bus, stack.cell)
            try:
                deadline = time.monotonic() + 30
                while monitor.last_status is None and time.monotonic() < deadline:
                    time.sleep(0.05)
                assert monitor.last_status is not None, "no safety status from the stack"
                time.sleep(DURATION)
                d_stack = dict(monitor.d_min)
            finally:
                monitor.close()
    scenario = builtin_scenario("hard", 1)
    scenario.safety = dict(scenario.safety, epsilon=0.02)  # the services' margin
    res = run_simulation(scenario, "hcbf", seed=1, duration=DURATION, model=RobotModel(geometry="fr3_hand"))
    d_sim = {o["name"]: o["d_min_reference"] for o in res.obstacles}  # the monitor measures the same
    assert set(d_stack) == set(d_sim) == {"red", "blue", "green"}, (d_stack, d_sim)
    for d in (d_stack, d_sim):
        assert d["red"] > -VIOLATION_TOLERANCE, d  # the strict level holds in both
        assert min(d.values()) < 0.05, d  # and the spheres did reach the arm (not a vacuous check)
    print(f"\nstack d_min {d_stack}\nsim   d_min {d_sim}")
