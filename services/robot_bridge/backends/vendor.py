"""What the two FR3 backends share: vendor settings, loading the vendor package or its fake."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.robot_bridge.backends.base import BackendError, BackendUnavailable

#: backend name -> (import name, pip install)
VENDOR_PACKAGES: dict[str, tuple[str, str]] = {
    "franky": ("franky", "pip install 'hcbf[fr3-franky]'  (franky-control)"),
    "pylibfranka": ("pylibfranka", "pip install 'hcbf[fr3-libfranka]'  (pylibfranka)"),
}


@dataclass
class CollisionBehavior:
    """Contact thresholds of the FR3 (Nm per joint, N/Nm per Cartesian axis). A contact above
    the upper threshold is a reflex (the robot stops, the bridge goes to mode ``fault``)."""

    lower_torque: list[float] = field(default_factory=lambda: [20.0] * 7)
    upper_torque: list[float] = field(default_factory=lambda: [20.0] * 7)
    lower_force: list[float] = field(default_factory=lambda: [30.0] * 6)
    upper_force: list[float] = field(default_factory=lambda: [30.0] * 6)

    def validate(self, prefix: str = "collision") -> None:
        for name, size in (("lower_torque", 7), ("upper_torque", 7), ("lower_force", 6), ("upper_force", 6)):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (size,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"{prefix}.{name} must be {size} finite thresholds > 0, got {getattr(self, name)!r}")
        if np.any(np.asarray(self.lower_torque) > np.asarray(self.upper_torque)) or np.any(
            np.asarray(self.lower_force) > np.asarray(self.upper_force)
        ):
            raise ValueError(f"{prefix}: lower thresholds must not exceed the upper ones")


def load_vendor(backend: str, config: Any) -> Any:
    """The vendor module for ``backend`` (``franky`` / ``pylibfranka``), or its fake when
    ``config.fake_robot`` (a dry run: the fake FCI on a wall-time robot clock)."""
    module_name, install = VENDOR_PACKAGES[backend]
    if getattr(config, "fake_robot", False):
        if backend == "franky":
            from services.robot_bridge.fakes.franky import FakeFranky

            return FakeFranky(config.q0, manual_clock=False)
        from services.robot_bridge.fakes.pylibfranka import FakeLibfranka

        return FakeLibfranka(config.q0, manual_clock=False)
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendUnavailable(
            f"robot backend {backend!r} needs the Python package {module_name!r}, which is not installed "
            f"({exc}); install it with: {install}, or set backend: sim"
        ) from exc


def connect_error(backend: str, ip: str, exc: BaseException) -> BackendError:
    return BackendUnavailable(
        f"robot backend {backend!r}: cannot connect to the FR3 at robot_ip {ip!r}: {type(exc).__name__}: {exc}. "
        "Check that the robot is on, FCI is enabled in Desk, the brakes are open, and this host reaches it "
        "(ping; a direct cable to the control box); fix robot_ip otherwise"
    )
