"""A fake ``pylibfranka`` whose ``Robot`` talks to a :class:`~.fci.FciArm` instead of an FR3.

Same names and signatures as the official bindings for what the bridge uses:
``Robot(robot_ip_address, realtime_config)``, ``set_collision_behavior(lower_torque,
upper_torque, lower_force, upper_force)``, ``start_joint_velocity_control(ControllerMode)`` ->
``ActiveControlBase`` with ``readOnce() -> (RobotState, Duration)`` and
``writeOnce(JointVelocities)``, ``automatic_error_recovery()``, ``stop()``; errors are
``ControlException`` (reflexes, with libfranka's text naming the error) and
``NetworkException`` (unreachable robot). ``JointVelocities``, ``ControllerMode``,
``RealtimeConfig`` and the exception types are the real package's when it is installed.

Timing: ``readOnce`` returns the state of the newest robot cycle and the cycles since the
previous read. The command written after a read is the one the next robot cycle receives;
every further cycle that passes before the next write is a lost cycle (a late control loop).
With a manual clock each ``readOnce`` advances exactly one cycle plus any injected with
:meth:`FakeLibfranka.lose_cycles`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from services.robot_bridge.fakes.fci import FciArm, FciSettings
from services.robot_bridge.fakes.vendor import RobotClock, real_module, reflex_text


class _ControlException(RuntimeError):
    pass


class _NetworkException(RuntimeError):
    pass


class _JointVelocities:
    def __init__(self, dq) -> None:
        self.dq = list(dq)
        self.motion_finished = False


@dataclass
class FakeRobotState:
    q: list[float]
    dq: list[float]
    q_d: list[float]
    dq_d: list[float]
    ddq_d: list[float]
    control_command_success_rate: float
    current_errors: str = ""
    robot_mode: str = "kMove"


@dataclass
class FakeDuration:
    cycles: int

    def to_sec(self) -> float:
        return self.cycles * 1e-3

    def to_msec(self) -> int:
        return self.cycles


class FakeLibfranka:
    """Module-like object: ``FakeLibfranka(...).Robot`` replaces ``pylibfranka.Robot``."""

    def __init__(
        self,
        q0,
        *,
        settings: FciSettings | None = None,
        manual_clock: bool = True,
        reachable: bool = True,
        use_real: bool = True,
    ) -> None:
        real = real_module("pylibfranka") if use_real else None
        self.real = real
        self.ControlException = real.ControlException if real else _ControlException
        self.NetworkException = real.NetworkException if real else _NetworkException
        self.JointVelocities = real.JointVelocities if real else _JointVelocities
        self.ControllerMode = real.ControllerMode if real else SimpleNamespace(JointImpedance=0, CartesianImpedance=1)
        self.RealtimeConfig = real.RealtimeConfig if real else SimpleNamespace(kEnforce=0, kIgnore=1)
        self.arm = FciArm(q0, settings)
        self.clock = RobotClock(manual_clock)
        self.reachable = reachable
        self._inject_lost = 0
        self.collision_behavior: tuple | None = None
        fake = self

        class Robot:
            def __init__(self, robot_ip_address: str, realtime_config=None) -> None:
                if not fake.reachable:
                    raise fake.NetworkException(f"libfranka: Connection to FCI refused ({robot_ip_address})")
                self.address = robot_ip_address
                self.realtime_config = realtime_config
                fake.robot = self

            def set_collision_behavior(self, lower_torque, upper_torque, lower_force, upper_force) -> None:
                if len(lower_torque) != 7 or len(upper_torque) != 7 or len(lower_force) != 6 or len(upper_force) != 6:
                    raise fake.ControlException("libfranka: set_collision_behavior: wrong sizes")
                fake.collision_behavior = (list(lower_torque), list(upper_torque), list(lower_force), list(upper_force))

            def start_joint_velocity_control(self, controller_mode):
                if fake.arm.error:
                    raise fake.ControlException(reflex_text(fake.arm.error))
                fake.arm.start_motion()
                return _ActiveControl(fake)

            def automatic_error_recovery(self) -> None:
                fake.arm.recover()

            def read_once(self):
                return fake.state()

            def stop(self) -> None:
                fake.arm.in_motion = False

        self.Robot = Robot
        self.robot = None

    def lose_cycles(self, cycles: int) -> None:
        """Manual clock: the next ``readOnce`` comes ``cycles`` cycles late."""
        self._inject_lost += int(cycles)

    def state(self) -> FakeRobotState:
        a = self.arm
        return FakeRobotState(
            q=a.q.tolist(), dq=a.dq.tolist(), q_d=a.q_d.tolist(), dq_d=a.dq_d.tolist(), ddq_d=a.ddq_d.tolist(),
            control_command_success_rate=a.success_rate, current_errors=a.error,
        )


class _ActiveControl:
    def __init__(self, fake: FakeLibfranka) -> None:
        self._fake = fake
        self._pending: np.ndarray | None = None
        self._finished = False
        self._last_cycle = fake.clock.now_cycles()

    def readOnce(self):  # noqa: N802 - vendor name
        fake = self._fake
        if fake.arm.error:
            raise fake.ControlException(reflex_text(fake.arm.error))
        if self._finished:
            raise fake.ControlException("libfranka: readOnce after the motion finished")
        clock = fake.clock
        if clock.manual:
            clock.advance(1 + fake._inject_lost)
            fake._inject_lost = 0
        else:
            clock.sleep_until(self._last_cycle + 1)
        now = clock.now_cycles()
        passed = max(1, now - self._last_cycle)
        self._last_cycle = now
        for i in range(passed):
            fake.arm.cycle(self._pending if i == 0 else None)
            if fake.arm.error:
                raise fake.ControlException(reflex_text(fake.arm.error))
        self._pending = None
        return fake.state(), FakeDuration(passed)

    def writeOnce(self, command) -> None:  # noqa: N802 - vendor name
        fake = self._fake
        if fake.arm.error:
            raise fake.ControlException(reflex_text(fake.arm.error))
        self._pending = np.array(list(command.dq), dtype=float)
        if bool(getattr(command, "motion_finished", False)):
            fake.arm.cycle(self._pending)
            self._pending = None
            self._finished = True
            error = fake.arm.finish_motion()
            if error:
                raise fake.ControlException(reflex_text(error))
