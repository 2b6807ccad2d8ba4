"""The FR3 through the official bindings (``pylibfranka``): a 1 kHz readOnce/writeOnce loop.

``read`` is ``ActiveControlBase.readOnce()``: it blocks until the robot's next cycle, so the
robot's clock paces the bridge's control thread (``paces_loop``), and it reports how many
cycles passed since the previous read (``elapsed_periods``: the bridge advances the shaped
stream by as many periods, so the stream stays on robot time after a late cycle). ``write`` is
``writeOnce(JointVelocities)``. Any vendor exception (a reflex, a lost connection) becomes a
:class:`BackendError` carrying libfranka's text: the bridge latches mode ``fault``. ``recover``
runs ``automatic_error_recovery()`` and starts a new joint-velocity motion from rest.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.robot_bridge.backends.base import Backend, BackendError
from services.robot_bridge.backends.vendor import connect_error, load_vendor


class PylibfrankaBackend(Backend):
    name = "pylibfranka"
    paces_loop = True

    def __init__(self, config: Any, vendor: Any | None = None) -> None:
        self.config = config
        self.vendor = vendor if vendor is not None else load_vendor("pylibfranka", config)
        self.robot = None
        self.control = None
        self.elapsed_periods = 1
        self._q = None
        self._dq = None

    @property
    def period_s(self) -> float:
        return 1e-3

    @property
    def running(self) -> bool:
        return self.robot is not None

    def start(self, q0: np.ndarray | None = None) -> None:
        v = self.vendor
        rt = v.RealtimeConfig.kEnforce if self.config.realtime == "enforce" else v.RealtimeConfig.kIgnore
        try:
            self.robot = v.Robot(self.config.robot_ip, rt)
        except Exception as exc:
            raise connect_error(self.name, self.config.robot_ip, exc) from exc
        cb = self.config.collision
        try:
            self.robot.set_collision_behavior(cb.lower_torque, cb.upper_torque, cb.lower_force, cb.upper_force)
            self._start_motion()
        except Exception as exc:
            raise BackendError(f"pylibfranka: start failed: {exc}") from exc

    def _start_motion(self) -> None:
        self.control = self.robot.start_joint_velocity_control(self.vendor.ControllerMode.JointImpedance)
        self.read()

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        if self.control is None:
            raise BackendError("pylibfranka: no active motion (fault not recovered)")
        try:
            state, duration = self.control.readOnce()
        except Exception as exc:
            self.control = None
            raise BackendError(f"pylibfranka: {exc}") from exc
        self.elapsed_periods = max(1, int(round(duration.to_sec() * 1000)))
        self._q = np.array(state.q, dtype=float)
        self._dq = np.array(state.dq, dtype=float)
        return self._q.copy(), self._dq.copy()

    def write(self, qdot: np.ndarray) -> None:
        if self.control is None:
            raise BackendError("pylibfranka: no active motion (fault not recovered)")
        try:
            self.control.writeOnce(self.vendor.JointVelocities(np.asarray(qdot, dtype=float).tolist()))
        except Exception as exc:
            self.control = None
            raise BackendError(f"pylibfranka: {exc}") from exc

    def recover(self) -> None:
        try:
            self.robot.automatic_error_recovery()
            self._start_motion()
        except Exception as exc:
            self.control = None
            raise BackendError(f"pylibfranka: recovery failed: {exc}") from exc

    def stop(self) -> None:
        if self.robot is None:
            return
        try:
            if self.control is not None:
                cmd = self.vendor.JointVelocities([0.0] * 7)
                cmd.motion_finished = True
                self.control.writeOnce(cmd)
        except Exception as exc:
            raise BackendError(f"pylibfranka: stop: {exc}") from exc
        finally:
            self.control = None
            try:
                self.robot.stop()
            finally:
                self.robot = None
