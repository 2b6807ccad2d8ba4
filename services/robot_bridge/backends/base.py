"""The robot-backend interface: what the bridge needs from an arm, simulated or real.

A backend is one arm under joint-velocity control. The bridge calls, in this order::

    backend.start(q0)                  # once: connect, take control, arm at rest
    loop every backend.period_s:
        q, dq = backend.read()         # measured joint positions (rad) and velocities (rad/s)
        backend.write(qdot)            # joint-velocity command for the next control period
    backend.stop()                     # once: bring the arm to rest and release it

Contract for callers (the bridge's shaping stage, :mod:`services.robot_bridge.shaping`,
guarantees it, so a backend may rely on it):

* every command is finite, has one entry per joint, and respects the velocity limits
  ``|qdot_i| <= V_MAX_i``;
* consecutive commands differ by at most ``A_MAX_i * period_s`` per joint (10 rad/s^2 on the
  FR3: 0.01 rad/s per 1 ms period) and their differences by at most ``J_MAX_i * period_s^2``
  (jerk 5000 rad/s^3). libfranka aborts a motion whose command jumps
  (``joint_motion_generator_velocity_discontinuity``,
  ``..._acceleration_discontinuity``), and a late or missing command raises
  ``communication_constraints_violation`` (libfranka's control loop reports both);
* a motion starts at zero velocity (the first command after ``start`` is within
  ``A_MAX * period_s`` of zero) and ends at zero velocity: the bridge ramps down to exactly
  zero before it calls ``stop``. ``stop`` must still be safe when called at any velocity
  (after a crash of the caller's loop): it brings the arm to rest itself.

Contract for implementations:

* ``read`` returns *copies* (the caller may keep them) of shape ``(n_joints,)``;
* ``write`` applies the command from now until the next ``write`` (zero-order hold). For the
  real FR3 (1 kHz ``readOnce``/``writeOnce`` of pylibfranka) ``read`` blocks until the next
  control cycle, so the robot's clock paces the bridge; the simulated arm integrates in wall
  time and does not block;
* hardware or communication problems raise :class:`BackendError` (the bridge latches mode
  ``"fault"``, publishes why and flags its state stale, and never calls ``write`` again until
  an operator's recover request made ``recover`` succeed); a backend that cannot exist on this
  machine (missing vendor library, no robot) raises :class:`BackendUnavailable` from its
  factory, before anything connects.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

__all__ = ["Backend", "BackendError", "BackendUnavailable"]


class BackendError(RuntimeError):
    """The arm or its connection failed (a libfranka error, a lost link, a bad command)."""


class BackendUnavailable(BackendError):
    """This backend cannot run here (vendor library not installed, no robot configured)."""


class Backend(ABC):
    """One arm under joint-velocity control. See the module docstring for the contract."""

    #: Short identifier reported in ``RobotState.backend`` ("sim", "franky", "pylibfranka").
    name: str = "backend"
    #: ``read`` blocks until the robot's next cycle (the robot's clock paces the bridge).
    paces_loop: bool = False
    #: Control periods that passed up to the last ``read`` (more than 1 after a late cycle).
    elapsed_periods: int = 1
    #: Number of joints.
    n_joints: int = 7

    @property
    @abstractmethod
    def period_s(self) -> float:
        """The control period (s): one ``write`` per period (1 ms on the FR3)."""

    @abstractmethod
    def start(self, q0: np.ndarray | None = None) -> None:
        """Connect and take control; the arm is at rest. ``q0``: start configuration, where
        the backend can choose it (the simulation); a real robot starts where it stands."""

    @abstractmethod
    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured ``(q, dq)`` now (copies, shape ``(n_joints,)``)."""

    @abstractmethod
    def write(self, qdot: np.ndarray) -> None:
        """Joint-velocity command (rad/s) for the next control period; see the contract."""

    def recover(self) -> None:
        """Clear a robot fault and start a new motion from rest (operator request). Raises
        :class:`BackendError` if the robot cannot be recovered."""

    @abstractmethod
    def stop(self) -> None:
        """Bring the arm to rest and release control. Idempotent."""

    @property
    def running(self) -> bool:
        """True between ``start`` and ``stop``."""
        return False
