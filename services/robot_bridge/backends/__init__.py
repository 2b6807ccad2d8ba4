"""Robot backends of the bridge, by name: ``make_backend(name, config)``.

===============  ==========================================================================
``sim``          :class:`SimBackend`: kinematic FR3 under the velocity/acceleration limits
``franky``       the FR3 through franky-control (asynchronous ``JointVelocityMotion``)
``pylibfranka``  the FR3 through the official bindings (1 kHz readOnce/writeOnce)
===============  ==========================================================================

A factory takes the bridge configuration (``RobotBridgeConfig``: ``q0``, ``robot_ip``...) and
returns a :class:`Backend` that is not started yet; a vendor package that is not installed is
a :class:`BackendUnavailable` naming the install command. ``fake_robot: true`` runs the
franky/pylibfranka backend against the fake FCI (``services.robot_bridge.fakes``): a dry
run of the real code path without a robot. Adding a backend is one entry in ``BACKENDS``.
"""

from __future__ import annotations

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


def _make_sim(config: Any) -> Backend:
    return SimBackend(config.q0, period_s=1.0 / float(config.control_hz), strict=bool(getattr(config, "sim_strict", False)))


def _make_franky(config: Any) -> Backend:
    from services.robot_bridge.backends.franky_backend import FrankyBackend

    return FrankyBackend(config)


def _make_pylibfranka(config: Any) -> Backend:
    from services.robot_bridge.backends.pylibfranka_backend import PylibfrankaBackend

    return PylibfrankaBackend(config)


#: Backend name -> factory(config) -> Backend (not started).
BACKENDS: dict[str, Callable[[Any], Backend]] = {
    "sim": _make_sim,
    "franky": _make_franky,
    "pylibfranka": _make_pylibfranka,
}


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
