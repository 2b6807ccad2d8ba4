"""The controller service: robot state + task trajectory -> qdot_perf (Eq. 5-8).

Wiring, every cycle at ``rate_hz`` (100 Hz):

    input    hcbf/<cell>/robot/state          RobotState (newest only)
    task     services.controller.trajectories p_des(t), pdot_des(t), t = seconds since the loop started
    law      services.controller.ik           PerformanceController.qdot_perf (Eq. 5-8)
    output   hcbf/<cell>/controller/qdot_perf JointVelocityCommand(source="controller")

The controller knows nothing about the person: the safety service filters its output, and
only the filtered ``qdot_safe`` reaches the robot. With no robot state yet, or one older than
``state_timeout_s``, it publishes nothing (the safety service then treats qdot_perf as stale:
zero task velocity) and says so once per outage in the log.
"""

from __future__ import annotations

import logging
import threading
from enum import StrEnum

import numpy as np

from services.controller.config import ControllerConfig
from services.controller.ik import PerformanceController
from shared.bus import Bus
from shared.reason import Reason
from shared.robot.model import RobotModel
from shared.service import Inbound, Service
from shared.wire import JointVelocityCommand, Keys, RobotState, encode, make_header

log = logging.getLogger("hcbf")


class SkipKind(StrEnum):
    """Why a cycle published no qdot_perf."""

    NO_STATE = "no_state"
    STALE_STATE = "stale_state"
    JOINT_COUNT = "joint_count"  # the state's joints are not the model's
    NON_FINITE = "non_finite"  # the controller's own output


class ControllerService(Service):
    """Performance controller: follows the task trajectory, unaware of the person."""

    name = "controller"
    config_class = ControllerConfig

    def __init__(self, config: ControllerConfig, stop_event: threading.Event | None = None,
                 *, model: RobotModel | None = None) -> None:
        super().__init__(config, stop_event)
        self.model = model if model is not None else RobotModel()
        self.model.compute(self.model.q_mid)  # compiles (or loads) the numba kernels before the loop
        self.trajectory = config.build_trajectory()
        self.controller = PerformanceController(self.model, config.performance_config())
        self.state_timeout_ns = int(round(config.state_timeout_s * 1e9))
        self.t0_ns: int | None = None
        self.published = 0
        self.skipped = 0
        self.waiting: Reason[SkipKind] | None = None  # why the last cycle published nothing
        self.state_in = None
        self.out = None

    # -- wiring ------------------------------------------------------------------------
    def setup(self, bus: Bus, keys: Keys) -> None:
        self.state_in = self.inbox(bus, keys.robot_state, RobotState, "robot_state")
        self.out = bus.publisher(keys.qdot_perf)
        log.info("controller: trajectory %s at %.0f Hz", self.config.trajectory_config(), self.config.rate_hz)

    def tick(self, now_ns: int) -> None:
        command = self.cycle(now_ns, self.state_in.poll())
        if command is not None:
            self.out.put(encode(command))

    # -- one cycle (no transport: tested directly) --------------------------------------
    def task_time(self, now_ns: int) -> float:
        """Seconds since the first cycle (the trajectory clock)."""
        if self.t0_ns is None:
            self.t0_ns = now_ns
        return (now_ns - self.t0_ns) / 1e9

    def cycle(self, now_ns: int, state: Inbound[RobotState] | None) -> JointVelocityCommand | None:
        """This cycle's qdot_perf, or None without a fresh, usable robot state."""
        t = self.task_time(now_ns)
        if state is None:
            return self._skip(Reason(SkipKind.NO_STATE, "no robot state received yet"))
        age_ns = now_ns - state.recv_ns
        if age_ns > self.state_timeout_ns:
            return self._skip(
                Reason(SkipKind.STALE_STATE, f"robot state is stale (older than {self.config.state_timeout_s:g} s)")
            )
        msg = state.message
        if msg.q.shape != (self.model.n,):
            return self._skip(
                Reason(SkipKind.JOINT_COUNT, f"robot state has {msg.q.shape[0]} joints, the model {self.model.n}")
            )
        p_des, pdot_des = self.trajectory.sample(t)
        qdot = self.controller.qdot_perf(msg.q, p_des, pdot_des)
        if not np.all(np.isfinite(qdot)):  # cannot happen for finite inputs; never publish it
            return self._skip(Reason(SkipKind.NON_FINITE, "performance controller returned a non-finite command"))
        if self.waiting is not None:
            log.info("controller: publishing qdot_perf again (was: %s)", self.waiting)
            self.waiting = None
        self.published += 1
        return JointVelocityCommand(
            header=make_header(self.next_seq("qdot_perf")),
            qdot=qdot,
            source="controller",
            status="",
            state_stamp_ns=msg.header.stamp_ns,
            p_des=p_des,
            pdot_des=pdot_des,
        )

    def _skip(self, why: Reason[SkipKind]) -> None:
        self.skipped += 1
        if why != self.waiting:
            log.warning("controller: not publishing qdot_perf: %s", why)
            self.waiting = why
        return None
