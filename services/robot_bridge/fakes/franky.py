"""A fake ``franky`` whose ``Robot`` runs franky's 1 kHz loop against a :class:`~.fci.FciArm`.

Same names and signatures as franky-control 2.0 for what the bridge uses:
``Robot(fci_hostname, relative_dynamics_factor=..., realtime_config=...)``,
``relative_dynamics_factor`` (settable), ``set_collision_behavior(torque_thresholds,
force_thresholds)``, ``move(JointVelocityMotion(target, duration=Duration(ms)),
asynchronous=True)`` (a running motion is replaced seamlessly), ``current_joint_state``
(``position``, ``velocity``), ``has_errors``, ``poll_motion()``, ``recover_from_errors()``,
``stop()``; reflexes raise ``ControlException`` with libfranka's text, an unreachable robot
``NetworkException``. ``JointVelocityMotion``, ``Duration``, ``RelativeDynamicsFactor``,
``RealtimeConfig`` and the exceptions are the real package's when it is installed.

franky's documented tracking, reproduced at 1 kHz: a Ruckig velocity-interface generator with
the FR3 limits scaled by the relative dynamics factor (velocity, acceleration and jerk factors)
moves from the current command to the motion's target; once the target is reached it is held
for the motion's ``duration``, then the motion decelerates to rest by itself (an update
before that replaces the target). Each generated command goes through the FCI checks.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import ruckig

from services.robot_bridge.fakes.fci import DELTA_T, FciArm, FciSettings
from services.robot_bridge.fakes.vendor import RobotClock, real_module, reflex_text
from shared.robot import limits


class _Exception(RuntimeError):
    pass


class _ControlException(_Exception):
    pass


class _NetworkException(_Exception):
    pass


class _Duration:
    def __init__(self, ms: int) -> None:
        self._ms = int(ms)

    def to_sec(self) -> float:
        return self._ms / 1000.0


class _RelativeDynamicsFactor:
    def __init__(self, velocity: float = 1.0, acceleration: float | None = None, jerk: float | None = None) -> None:
        self.velocity = float(velocity)
        self.acceleration = float(velocity if acceleration is None else acceleration)
        self.jerk = float(velocity if jerk is None else jerk)


class _JointVelocityMotion:
    def __init__(self, target, duration=None, relative_dynamics_factor=1.0) -> None:
        self.target = np.asarray(target, dtype=float)
        self.duration = duration if duration is not None else _Duration(1000)
        self.relative_dynamics_factor = relative_dynamics_factor


@dataclass
class FakeJointState:
    position: np.ndarray
    velocity: np.ndarray


def _factors(rdf) -> tuple[float, float, float]:
    if isinstance(rdf, (int, float)):
        return float(rdf), float(rdf), float(rdf)
    return float(rdf.velocity), float(rdf.acceleration), float(rdf.jerk)


class FakeFranky:
    """Module-like object: ``FakeFranky(...).Robot`` replaces ``franky.Robot``."""

    def __init__(
        self,
        q0,
        *,
        settings: FciSettings | None = None,
        manual_clock: bool = True,
        reachable: bool = True,
        use_real: bool = True,
    ) -> None:
        real = real_module("franky") if use_real else None
        self.real = real
        self.Exception = real.Exception if real else _Exception
        self.ControlException = real.ControlException if real else _ControlException
        self.NetworkException = real.NetworkException if real else _NetworkException
        self.JointVelocityMotion = real.JointVelocityMotion if real else _JointVelocityMotion
        self.Duration = real.Duration if real else _Duration
        self.RelativeDynamicsFactor = real.RelativeDynamicsFactor if real else _RelativeDynamicsFactor
        self.RealtimeConfig = real.RealtimeConfig if real else SimpleNamespace(Enforce=0, Ignore=1)
        self.arm = FciArm(q0, settings)
        self.clock = RobotClock(manual_clock)
        self.reachable = reachable
        self.robot = None
        fake = self

        class Robot:
            def __init__(self, fci_hostname: str, relative_dynamics_factor=1.0, realtime_config=None, **_kw) -> None:
                if not fake.reachable:
                    raise fake.NetworkException(f"libfranka: Connection to FCI refused ({fci_hostname})")
                self.fci_hostname = fci_hostname
                self.relative_dynamics_factor = relative_dynamics_factor
                self.realtime_config = realtime_config
                self.collision_behavior = None
                self._loop = _FrankyLoop(fake, self)
                fake.robot = self

            def set_collision_behavior(self, torque_thresholds, force_thresholds) -> None:
                self.collision_behavior = (np.broadcast_to(torque_thresholds, 7).tolist(),
                                           np.broadcast_to(force_thresholds, 6).tolist())

            def move(self, motion, asynchronous: bool = False, **_kw) -> None:
                if fake.arm.error:
                    raise fake.ControlException(reflex_text(fake.arm.error))
                self._loop.update(motion)

            @property
            def current_joint_state(self) -> FakeJointState:
                self._loop.catch_up()
                return FakeJointState(fake.arm.q, fake.arm.dq)

            @property
            def has_errors(self) -> bool:
                self._loop.catch_up()
                return bool(fake.arm.error)

            @property
            def is_in_control(self) -> bool:
                return fake.arm.in_motion

            def poll_motion(self) -> bool:
                self._loop.catch_up()
                if fake.arm.error:
                    raise fake.ControlException(reflex_text(fake.arm.error))
                return fake.arm.in_motion

            def recover_from_errors(self) -> bool:
                fake.arm.recover()
                self._loop.reset()
                return True

            def stop(self) -> None:
                self._loop.stop()

        self.Robot = Robot

    def advance(self, cycles: int = 1) -> None:
        """Manual clock: run franky's loop for ``cycles`` robot cycles."""
        self.clock.advance(cycles)
        if self.robot is not None:
            self.robot._loop.catch_up()


class _FrankyLoop:
    """franky's motion loop: Ruckig towards the motion target, one FCI command per cycle."""

    def __init__(self, fake: FakeFranky, robot) -> None:
        self.fake = fake
        self.robot = robot
        n = limits.N_JOINTS
        self.otg = ruckig.Ruckig(n, DELTA_T)
        self.inp = ruckig.InputParameter(n)
        self.out = ruckig.OutputParameter(n)
        self.inp.control_interface = ruckig.ControlInterface.Velocity
        self.inp.synchronization = ruckig.Synchronization.No
        self.lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        self.v = np.zeros(limits.N_JOINTS)
        self.a = np.zeros(limits.N_JOINTS)
        self.target = np.zeros(limits.N_JOINTS)
        self.hold_cycles = 0
        self.reached_at: int | None = None
        self.cycle = self.fake.clock.now_cycles()

    def update(self, motion) -> None:
        with self.lock:
            self.catch_up_locked()
            target = np.asarray(motion.target, dtype=float)
            if not self.fake.arm.in_motion:
                self.fake.arm.start_motion()
                self.v[:] = 0.0
                self.a[:] = 0.0
            self.target = target
            self.hold_cycles = int(round(motion.duration.to_sec() / DELTA_T))
            self.reached_at = None
            self.rdf = motion.relative_dynamics_factor

    def stop(self) -> None:
        with self.lock:
            self.target = np.zeros(limits.N_JOINTS)
            self.hold_cycles = 0

    def catch_up(self) -> None:
        with self.lock:
            self.catch_up_locked()

    def catch_up_locked(self) -> None:
        now = self.fake.clock.now_cycles()
        while self.cycle < now:
            self.cycle += 1
            self._one_cycle()

    def _one_cycle(self) -> None:
        arm = self.fake.arm
        if not arm.in_motion or arm.error:
            return
        fv, fa, fj = _factors(self.robot.relative_dynamics_factor)
        mv, ma, mj = _factors(getattr(self, "rdf", 1.0))
        target = self.target
        if self.reached_at is not None and self.cycle - self.reached_at > self.hold_cycles:
            target = np.zeros(limits.N_JOINTS)
        target = np.clip(target, -limits.V_MAX * fv * mv, limits.V_MAX * fv * mv)
        inp = self.inp
        inp.current_position = arm.q_d.tolist()
        inp.current_velocity = self.v.tolist()
        inp.current_acceleration = self.a.tolist()
        inp.target_velocity = target.tolist()
        inp.target_acceleration = [0.0] * limits.N_JOINTS
        inp.max_velocity = (limits.V_MAX + 1).tolist()
        inp.max_acceleration = (limits.A_MAX * fa * ma).tolist()
        inp.max_jerk = (limits.J_MAX * fj * mj).tolist()
        self.otg.update(inp, self.out)
        self.v = np.array(self.out.new_velocity)
        self.a = np.array(self.out.new_acceleration)
        done = (np.abs(self.v - target) < 1e-12) & (np.abs(self.a) < 1e-9)
        self.v = np.where(done, target, self.v)
        self.a = np.where(done, 0.0, self.a)
        if self.reached_at is None and np.all(done) and np.array_equal(target, self.target):
            self.reached_at = self.cycle
        arm.cycle(self.v)
        if (
            not arm.error and not np.any(target) and not np.any(self.v) and self.reached_at is not None
            and self.cycle - self.reached_at > self.hold_cycles
        ):
            arm.finish_motion()  # franky ends a motion that came to rest by itself
