"""Compile the numba kernels into their on-disk cache once (``python -m hcbf.precompile``).

The kernels (``shared.robot.kernels``, ``services.safety.kernels``) are compiled on first use
and cached beside their modules (``cache=True``). In a fresh environment that first use is the
safety service's start-up warm-up, which then takes seconds: ``hcbf up``'s first run would show
no safety status for its first ~9 s. ``scripts/setup-venv.sh`` runs this module once after
installing, so that cost is paid while the environment is created. It builds the services'
filter, controller and robot bridge (with the simulated arm) objects with their default
configuration (the same types the services pass, hence the same cached signatures) and opens
no session.
"""

from __future__ import annotations

import sys
import time


def main() -> int:
    t0 = time.monotonic()
    from services.controller.config import ControllerConfig
    from services.controller.service import ControllerService
    from services.robot_bridge.backends.sim import SimBackend
    from services.robot_bridge.config import RobotBridgeConfig
    from services.robot_bridge.service import RobotBridgeService
    from services.safety.config import SafetyServiceConfig
    from services.safety.service import SafetyService

    SafetyService(SafetyServiceConfig())  # its warm-up runs the fast path and one QP cycle
    ControllerService(ControllerConfig())
    sim = SimBackend(RobotBridgeConfig().q0)
    RobotBridgeService(RobotBridgeConfig(), backend=sim)  # the shaping stage's kernels
    sim.start()  # the simulated arm's kernels
    sim.stop()
    print(f"hcbf precompile: kernels compiled and cached in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
