"""The FR3 through franky (``franky-control``): asynchronous ``JointVelocityMotion`` updates.

franky runs its own 1 kHz loop (Ruckig, libfranka) in C++. Every bridge period ``write``
hands it the shaped velocity as the new target of a ``JointVelocityMotion`` (a running motion
is replaced seamlessly) with a short ``duration``: if the bridge's loop stalled, franky holds
that target for ``franky_hold_ms`` and then brakes by itself. franky's dynamics are set no
looser than the shaping stage's limits (``relative_dynamics_factor``, validated in the
config), so its Ruckig tracks the already-shaped stream without adding anything the limits
forbid. Reflexes surface as ``ControlException`` from ``move``/``poll_motion`` or as
``has_errors``: a :class:`BackendError` with franky's text, latched by the bridge as
``fault``. ``recover`` is ``recover_from_errors()``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.robot_bridge.backends.base import Backend, BackendError
from services.robot_bridge.backends.vendor import connect_error, load_vendor


class FrankyBackend(Backend):
    name = "franky"
    paces_loop = False

    def __init__(self, config: Any, vendor: Any | None = None) -> None:
        self.config = config
        self.vendor = vendor if vendor is not None else load_vendor("franky", config)
        self.robot = None
        self.elapsed_periods = 1
        self._faulted = False

    @property
    def period_s(self) -> float:
        return 1e-3

    @property
    def running(self) -> bool:
        return self.robot is not None

    def start(self, q0: np.ndarray | None = None) -> None:
        v = self.vendor
        rt = v.RealtimeConfig.Enforce if self.config.realtime == "enforce" else v.RealtimeConfig.Ignore
        f = float(self.config.relative_dynamics_factor)
        try:
            self.robot = v.Robot(self.config.robot_ip, realtime_config=rt)
        except Exception as exc:
            raise connect_error(self.name, self.config.robot_ip, exc) from exc
        try:
            self.robot.relative_dynamics_factor = v.RelativeDynamicsFactor(f, f, f)
            cb = self.config.collision
            self.robot.set_collision_behavior(cb.upper_torque, cb.upper_force)
        except Exception as exc:
            raise BackendError(f"franky: start failed: {exc}") from exc

    def _check(self) -> None:
        robot = self.robot
        if robot is None:
            raise BackendError("franky: not started")
        if self._faulted:
            raise BackendError("franky: fault not recovered")
        try:
            if robot.has_errors:
                robot.poll_motion()  # raises the motion's exception with franky's text
                raise BackendError("franky: the robot reports errors")
        except BackendError:
            self._faulted = True
            raise
        except Exception as exc:
            self._faulted = True
            raise BackendError(f"franky: {exc}") from exc

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        self._check()
        try:
            js = self.robot.current_joint_state
            return np.array(js.position, dtype=float), np.array(js.velocity, dtype=float)
        except Exception as exc:
            self._faulted = True
            raise BackendError(f"franky: cannot read the joint state: {exc}") from exc

    def write(self, qdot: np.ndarray) -> None:
        self._check()
        v = self.vendor
        try:
            motion = v.JointVelocityMotion(
                np.asarray(qdot, dtype=float), duration=v.Duration(int(self.config.franky_hold_ms))
            )
            self.robot.move(motion, asynchronous=True)
        except Exception as exc:
            self._faulted = True
            raise BackendError(f"franky: {exc}") from exc

    def recover(self) -> None:
        try:
            ok = self.robot.recover_from_errors()
        except Exception as exc:
            raise BackendError(f"franky: recovery failed: {exc}") from exc
        if ok is False:
            raise BackendError("franky: recover_from_errors() reported failure")
        self._faulted = False

    def stop(self) -> None:
        if self.robot is None:
            return
        try:
            self.robot.stop()
        except Exception as exc:
            raise BackendError(f"franky: stop: {exc}") from exc
        finally:
            self.robot = None
