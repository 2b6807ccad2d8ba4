"""Robot backends of the bridge, by name: ``make_backend(name, config)``.

=========  ===================================================================================
``sim``    :class:`SimBackend`: kinematic FR3 under the velocity/acceleration limits (default)
``fr3``    the real Franka Research 3 (pylibfranka or franky, 1 kHz). Not available yet: the
           factory raises :class:`BackendUnavailable` explaining what it needs.
=========  ===================================================================================

A factory takes the bridge configuration (``RobotBridgeConfig``: ``q0``, ``control_hz``...)
and returns a :class:`Backend` that is not started yet. Adding a backend is one entry in
``BACKENDS``; ``RobotBridgeConfig.validate`` checks names against it.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import Any

from services.robot_bridge.backends.base import Backend, BackendError, BackendUnavailable
from services.robot_bridge.backends.sim import SimBackend

__all__ = [
    "BACKENDS",
    "Backend",
    "BackendError",
    "BackendUnavailable",
    "SimBackend",
    "make_backend",
]

#: Vendor Python packages (import name -> PyPI name) a real FR3 backend can be built on.
FR3_VENDOR_MODULES: dict[str, str] = {"pylibfranka": "pylibfranka", "franky": "franky-control"}


def _make_sim(config: Any) -> Backend:
    return SimBackend(config.q0, period_s=1.0 / float(config.control_hz))


def _make_fr3(config: Any) -> Backend:
    found = [name for name in FR3_VENDOR_MODULES if importlib.util.find_spec(name) is not None]
    needs = " or ".join(f"{mod} (pip install {pkg})" for mod, pkg in FR3_VENDOR_MODULES.items())
    if not found:
        raise BackendUnavailable(
            f"robot backend 'fr3' is not available on this machine: it needs {needs} and a "
            "Franka Research 3 reachable on the network (FCI enabled); use backend 'sim' otherwise"
        )
    raise BackendUnavailable(
        f"robot backend 'fr3' is not available on this machine: {', '.join(found)} is installed "
        "but the FR3 backend is not implemented in this version (it needs a robot to be tested "
        "against); use backend 'sim'"
    )


#: Backend name -> factory(config) -> Backend (not started).
BACKENDS: dict[str, Callable[[Any], Backend]] = {"sim": _make_sim, "fr3": _make_fr3}


def make_backend(name: str, config: Any) -> Backend:
    """The backend called ``name`` for ``config`` (a ``RobotBridgeConfig``), not started.

    Raises ``ValueError`` naming the config option for an unknown name, and
    :class:`BackendUnavailable` for a known backend that cannot run on this machine.
    """
    factory = BACKENDS.get(name)
    if factory is None:
        choices = ", ".join(repr(k) for k in sorted(BACKENDS))
        raise ValueError(f"unknown robot backend {name!r} (config key 'backend'); choose one of {choices}")
    return factory(config)
