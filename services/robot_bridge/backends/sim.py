"""The simulated FR3: a :class:`~shared.robot.kinematic.KinematicArm` run in wall time.

The arm is a plant sampled at ``period_s`` (1 ms, the FR3's control period) whatever the
bridge loop does: every ``read``/``write`` first advances the arm by the whole periods of
(injectable) clock time that passed since the last advance, under the command last written
(zero-order hold, as a real drive holds its set point). A late bridge tick therefore shows up
as a longer hold, exactly as it would on hardware, and the wall-clock behaviour of the
bridge (watchdog timeout, deceleration time) can be measured end to end. If the clock jumps
by more than ``max_catchup_s`` (a suspended process), the excess is dropped: simulated time
pauses instead of integrating a burst.

The arm itself clips to the velocity limits and rate-limits to the acceleration limit, so
even a caller that broke the backend contract could not make it move unphysically; such
commands are counted in ``violations`` (``strict=True`` raises :class:`BackendError`
instead, as libfranka would abort the motion).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from services.robot_bridge.backends.base import Backend, BackendError
from shared.robot import kernels, limits
from shared.robot.kinematic import KinematicArm

__all__ = ["SimBackend"]

_REL_TOL = 1e-9  # float slack on the limit checks (a limiter output exactly at the limit is fine)


class SimBackend(Backend):
    """Kinematic FR3 integrated at ``1 / period_s`` in clock time."""

    name = "sim"

    def __init__(
        self,
        q0: Sequence[float] | np.ndarray,
        period_s: float = limits.CONTROL_PERIOD,
        *,
        q_min: np.ndarray = limits.Q_MIN,
        q_max: np.ndarray = limits.Q_MAX,
        v_max: np.ndarray = limits.V_MAX,
        a_max: np.ndarray = limits.A_MAX,
        clock: Callable[[], int] = time.monotonic_ns,
        max_catchup_s: float = 0.1,
        strict: bool = False,
    ) -> None:
        self.q0 = np.array(q0, dtype=float)
        self.n_joints = int(self.q0.shape[0])
        if self.q0.shape != (self.n_joints,) or not np.all(np.isfinite(self.q0)):
            raise ValueError(f"q0 must be a finite vector, got {q0!r}")
        if not (np.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self._period_s = float(period_s)
        self._period_ns = max(1, int(round(period_s * 1e9)))
        n = self.n_joints
        self.q_min, self.q_max, self.v_max, self.a_max = (
            np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy() for x in (q_min, q_max, v_max, a_max)
        )
        self.clock = clock
        self.max_catchup_steps = max(1, int(max_catchup_s / self._period_s))
        self.strict = strict
        self.arm: KinematicArm | None = None
        self._command = np.zeros(n)
        self._t_ns = 0
        #: Contract breaches seen in ``write`` (see the base module), by kind.
        self.violations: dict[str, int] = {}
        #: Simulated steps integrated, and clock time dropped because of ``max_catchup_s``.
        self.steps = 0
        self.dropped_s = 0.0
        #: ``stop`` found the arm still moving and had to brake it itself.
        self.stopped_while_moving = 0
        #: The compiled arm step and command checks (``shared.robot.kernels``; False: NumPy).
        self.use_kernels = kernels.ENABLED

    # -- Backend -----------------------------------------------------------------------
    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def running(self) -> bool:
        return self.arm is not None

    def start(self, q0: np.ndarray | None = None) -> None:
        q = self.q0 if q0 is None else np.array(q0, dtype=float)
        if q.shape != (self.n_joints,) or not np.all(np.isfinite(q)):
            raise BackendError(f"sim: start configuration must be {self.n_joints} finite angles, got {q0!r}")
        if np.any(q < self.q_min) or np.any(q > self.q_max):
            raise BackendError(f"sim: start configuration {q.tolist()} is outside the joint limits")
        self.arm = KinematicArm(q, self.q_min, self.q_max, self.v_max, self.a_max, use_kernels=self.use_kernels)
        self._command = np.zeros(self.n_joints)
        if self.use_kernels:  # compile (or load the cache) now, not in the first period
            kernels.arm_step(q, self._command, self._command, self.q_min, self.q_max, self.v_max, self.a_max,
                             self._period_s, np.empty((2, self.n_joints)))
            kernels.command_violations(self._command, self._command, self.v_max, self.a_max, self._period_s, 1 + _REL_TOL)
            kernels.finite(self._command)
        self._t_ns = self.clock()

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        arm = self._running_arm()
        self._advance()
        return arm.q.copy(), arm.dq.copy()

    def write(self, qdot: np.ndarray) -> None:
        self._running_arm()
        cmd = np.array(qdot, dtype=float)
        if cmd.shape != (self.n_joints,):
            raise BackendError(f"sim: command must have shape ({self.n_joints},), got {cmd.shape}")
        if not (kernels.finite(cmd) if self.use_kernels else np.isfinite(cmd).all()):
            raise BackendError(f"sim: non-finite command {cmd.tolist()}")
        self._advance()  # the previous command holds until now
        if self.use_kernels:
            # |cmd| > v_max (1 + tol) and |cmd - previous| > a_max dt (1 + tol) + 1e-12, compiled
            broken = kernels.command_violations(cmd, self._command, self.v_max, self.a_max, self._period_s, 1 + _REL_TOL)
        else:
            broken = int((np.abs(cmd) > self.v_max * (1 + _REL_TOL)).any())
            broken |= 2 * int((np.abs(cmd - self._command) > self.a_max * self._period_s * (1 + _REL_TOL) + 1e-12).any())
        if broken & 1:
            self._violation("velocity_limit", cmd)
        if broken & 2:
            self._violation("velocity_discontinuity", cmd)
        self._command = cmd

    def stop(self) -> None:
        arm = self.arm
        if arm is None:
            return
        self._advance()
        if np.any(arm.dq != 0.0):
            # The caller should have ramped down; brake at the acceleration limit (in
            # simulated time: the ramp is not played out in wall time).
            self.stopped_while_moving += 1
            for _ in range(100_000):
                arm.step(np.zeros(self.n_joints), self._period_s)
                if not np.any(arm.dq):
                    break
        self.arm = None
        self._command = np.zeros(self.n_joints)

    # -- inspection --------------------------------------------------------------------
    @property
    def command(self) -> np.ndarray:
        """The command currently held."""
        return self._command.copy()

    @property
    def limit_hits(self) -> int:
        """Steps in which a joint reached its position limit (a real FR3 would fault)."""
        return 0 if self.arm is None else self.arm.limit_hits

    # -- internals ---------------------------------------------------------------------
    def _running_arm(self) -> KinematicArm:
        if self.arm is None:
            raise BackendError("sim: backend not started (call start() first)")
        return self.arm

    def _advance(self) -> None:
        arm = self.arm
        now = self.clock()
        steps = (now - self._t_ns) // self._period_ns
        if steps <= 0:
            return
        if steps > self.max_catchup_steps:
            self.dropped_s += (steps - self.max_catchup_steps) * self._period_s
            self._t_ns += (steps - self.max_catchup_steps) * self._period_ns
            steps = self.max_catchup_steps
        for _ in range(int(steps)):
            arm.step(self._command, self._period_s)
        self.steps += int(steps)
        self._t_ns += int(steps) * self._period_ns

    def _violation(self, kind: str, cmd: np.ndarray) -> None:
        self.violations[kind] = self.violations.get(kind, 0) + 1
        if self.strict:
            raise BackendError(f"sim: {kind} (command {np.round(cmd, 6).tolist()}, previous "
                               f"{np.round(self._command, 6).tolist()})")
