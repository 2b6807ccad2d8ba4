"""The robot side of the FCI for a joint-velocity motion: libfranka's checks at 1 kHz.

:class:`FciArm` receives at most one command per 1 ms robot cycle (``cycle(dq_c)``; ``None``
is a lost cycle) and applies what the FR3 firmware checks before it moves (libfranka
``rate_limiting.h`` for the FR3: ``kMaxJointAcceleration = 10 - kLimitEps``,
``kMaxJointJerk = 5000 - kLimitEps``, ``kLimitEps = 1e-3``, ``kTolNumberPacketsLost = 0``):

* finite command                                      -> ``joint_motion_generator_velocity_limits_violation``
* ``lower(q_d) <= dq_c <= upper(q_d)``, position-dependent limits at the desired position
                                                      -> ``joint_motion_generator_velocity_limits_violation``
* ``|dq_c - dq_prev| / dt <= 10 - eps``                -> ``joint_motion_generator_velocity_discontinuity``
* ``|ddq_c - ddq_prev| / dt <= 5000 - eps``            -> ``joint_motion_generator_acceleration_discontinuity``
* ``q_d`` inside the joint limits                      -> ``joint_motion_generator_position_limits_violation``
* a motion starts from rest (the first command is differentiated against zero) and is
  finished at zero velocity and acceleration        -> the discontinuity errors above
* lost cycles: the motion generator keeps the last command; more than
  ``max_consecutive_lost`` lost cycles in a row, or a command success rate below
  ``min_success_rate`` over the last ``success_window`` cycles, is
  ``communication_constraints_violation``.

Finite differences use the time between the received commands (``k`` cycles after ``k - 1``
lost ones; a jerk divides by the distance between the two acceleration windows' centres), so a late but consistent command is not a discontinuity; the FR3 expects no
losses (``kTolNumberPacketsLost = 0``), so the defaults tolerate only a few. The first error
aborts the motion: :attr:`error` holds its libfranka name and the arm stops (the real robot
brakes; here it is at rest at once, which is all the bridge can observe anyway).

The measured state ``q``/``dq`` follows the desired one exactly (an ideal joint controller):
the bridge and the benchmark judge the command stream, not the robot's tracking.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from shared.robot import limits

KLIMIT_EPS = 1e-3
MAX_JOINT_ACCELERATION = limits.A_MAX - KLIMIT_EPS
MAX_JOINT_JERK = limits.J_MAX - KLIMIT_EPS
DELTA_T = limits.CONTROL_PERIOD
#: Float slack of the checks (a command exactly at a limit, rounding of the differences).
_TOL = 1e-9

ERROR_NAMES: tuple[str, ...] = (
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "joint_motion_generator_position_limits_violation",
    "communication_constraints_violation",
)


@dataclass
class FciSettings:
    """What the fake robot tolerates (defaults: the FR3's)."""

    max_consecutive_lost: int = 3
    min_success_rate: float = 0.9
    success_window: int = 100


class FciArm:
    """One FR3 under a joint-velocity motion, cycle by cycle (module docstring)."""

    def __init__(self, q0: np.ndarray, settings: FciSettings | None = None) -> None:
        self.settings = settings or FciSettings()
        self.q_d = np.array(q0, dtype=float)
        self.dq_d = np.zeros(limits.N_JOINTS)
        self.ddq_d = np.zeros(limits.N_JOINTS)
        self.error = ""
        self.in_motion = False
        self.cycles = 0
        self.lost = 0
        self.received = 0
        self._lost_run = 0
        self._since_last = 1  # cycles since the last received command
        self._k_prev = 1
        self._recent: deque[bool] = deque(maxlen=self.settings.success_window)
        #: Largest finite-difference acceleration and jerk seen per joint (for the benchmark).
        self.max_abs_acc = np.zeros(limits.N_JOINTS)
        self.max_abs_jerk = np.zeros(limits.N_JOINTS)

    # -- state as the robot reports it -------------------------------------------------------
    @property
    def q(self) -> np.ndarray:
        return self.q_d.copy()

    @property
    def dq(self) -> np.ndarray:
        return self.dq_d.copy()

    @property
    def success_rate(self) -> float:
        return float(np.mean(self._recent)) if self._recent else 1.0

    @property
    def missed_cycle_rate(self) -> float:
        return self.lost / self.cycles if self.cycles else 0.0

    # -- motion --------------------------------------------------------------------------
    def start_motion(self) -> None:
        if self.error:
            raise RuntimeError(f"robot in reflex: {self.error}")
        self.in_motion = True
        self.dq_d[:] = 0.0
        self.ddq_d[:] = 0.0
        self._lost_run = 0
        self._since_last = 1
        self._k_prev = 1

    def finish_motion(self) -> str:
        """End the motion (``motion_finished``): it must be at rest."""
        # The last step of a jerk-limited stop leaves at most j dt of finite-difference acceleration.
        if self.in_motion and not self.error and (
            np.any(np.abs(self.dq_d) > 1e-6) or np.any(np.abs(self.ddq_d) > MAX_JOINT_JERK * DELTA_T)
        ):
            self._abort("joint_motion_generator_velocity_discontinuity")
        self.in_motion = False
        return self.error

    def recover(self) -> None:
        """libfranka's automatic error recovery: clears the reflex (the arm is at rest)."""
        self.error = ""
        self.in_motion = False
        self.dq_d[:] = 0.0
        self.ddq_d[:] = 0.0

    def cycle(self, dq_c: np.ndarray | None) -> str:
        """One 1 ms robot cycle with the command received in it (``None``: lost). Returns the
        error that aborted the motion ("" while it runs)."""
        if not self.in_motion or self.error:
            return self.error
        self.cycles += 1
        s = self.settings
        if dq_c is None:
            self.lost += 1
            self._lost_run += 1
            self._since_last += 1
            self._recent.append(False)
            self.q_d = self.q_d + self.dq_d * DELTA_T  # holds the last command
            if self._lost_run > s.max_consecutive_lost or (
                len(self._recent) == self._recent.maxlen and self.success_rate < s.min_success_rate
            ):
                self._abort("communication_constraints_violation")
            return self.error
        self.received += 1
        self._recent.append(True)
        self._lost_run = 0
        k = self._since_last
        self._since_last = 1
        v = np.asarray(dq_c, dtype=float)
        if v.shape != (limits.N_JOINTS,) or not np.all(np.isfinite(v)):
            return self._abort("joint_motion_generator_velocity_limits_violation")
        lo, hi = limits.position_dependent_velocity_limits(self.q_d)
        if np.any(v > hi + _TOL) or np.any(v < lo - _TOL):
            return self._abort("joint_motion_generator_velocity_limits_violation")
        acc = (v - self.dq_d) / (k * DELTA_T)
        # The two accelerations are averages over windows whose centres are (k + k_prev) / 2
        # cycles apart.
        jerk = (acc - self.ddq_d) / ((k + self._k_prev) / 2 * DELTA_T)
        self._k_prev = k
        self.max_abs_acc = np.maximum(self.max_abs_acc, np.abs(acc))
        self.max_abs_jerk = np.maximum(self.max_abs_jerk, np.abs(jerk))
        if np.any(np.abs(acc) > MAX_JOINT_ACCELERATION + _TOL):
            return self._abort("joint_motion_generator_velocity_discontinuity")
        if np.any(np.abs(jerk) > MAX_JOINT_JERK + _TOL):
            return self._abort("joint_motion_generator_acceleration_discontinuity")
        self.q_d = self.q_d + v * DELTA_T
        self.dq_d, self.ddq_d = v, acc
        if np.any(self.q_d < limits.Q_MIN) or np.any(self.q_d > limits.Q_MAX):
            return self._abort("joint_motion_generator_position_limits_violation")
        return ""

    def _abort(self, name: str) -> str:
        self.error = name
        self.in_motion = False
        self.dq_d[:] = 0.0
        self.ddq_d[:] = 0.0
        return name
