"""A kinematic arm: joint positions integrate the commanded velocity under the FR3 limits.

Used by the simulated robot bridge and the in-process simulation. Each step the command is
clipped to the velocity limits and rate-limited to the acceleration limit (what libfranka's
rate limiter and the FR3 itself impose), then ``q`` integrates the applied velocity. Joint
positions are clamped to the limits and a hit is counted (a real FR3 would fault there).

``step`` runs a compiled kernel (``shared.robot.kernels.arm_step``, the reference's operations
in its order: the same numbers bit for bit); ``step_reference`` is the NumPy code it is tested
against (``tests/unit/test_kinematic.py``). The simulated bridge steps it every millisecond.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.robot import kernels


@dataclass
class KinematicArm:
    q: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    dq: np.ndarray = field(default=None)  # type: ignore[assignment]
    limit_hits: int = 0
    non_finite_commands: int = 0
    #: The compiled ``step`` (False: ``step_reference``, NumPy).
    use_kernels: bool = kernels.ENABLED

    def __post_init__(self) -> None:
        self.q = np.array(self.q, dtype=float)
        n = self.q.shape[0]
        self.dq = np.zeros(n) if self.dq is None else np.array(self.dq, dtype=float)
        for name in ("q_min", "q_max", "v_max", "a_max"):
            setattr(self, name, np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (n,)).copy())

    @classmethod
    def for_model(cls, model, q0: np.ndarray) -> "KinematicArm":
        return cls(q0, model.q_min, model.q_max, model.v_max, model.a_max)

    def applied_velocity(self, qdot_cmd: np.ndarray, dt: float) -> np.ndarray:
        """The velocity the arm would actually take for ``qdot_cmd`` over ``dt``."""
        cmd = np.asarray(qdot_cmd, dtype=float)
        # min(max()) rather than np.clip, .all() rather than np.all: the same values, without
        # their dispatch (this runs every simulated millisecond).
        if cmd.shape != self.dq.shape or not np.isfinite(cmd).all():
            # Never integrate garbage: treat it as a request to stop.
            self.non_finite_commands += 1
            cmd = np.zeros_like(self.dq)
        v_max = self.v_max
        cmd = np.minimum(np.maximum(cmd, -v_max), v_max)
        step = self.a_max * dt
        dq = self.dq
        return np.minimum(np.maximum(cmd, dq - step), dq + step)

    def step(self, qdot_cmd: np.ndarray, dt: float) -> np.ndarray:
        """Advance by ``dt`` under ``qdot_cmd``; returns the new joint positions."""
        if not self.use_kernels:
            return self.step_reference(qdot_cmd, dt)
        cmd = np.asarray(qdot_cmd, dtype=float)
        if cmd.shape != self.dq.shape:
            cmd = np.full(self.dq.shape, np.nan)  # counted and treated as a stop, as in the reference
        else:
            cmd = kernels.owned(cmd)  # one compiled signature
        out = np.empty((2, self.dq.shape[0]))
        hit, valid = kernels.arm_step(self.q, self.dq, cmd, self.q_min, self.q_max, self.v_max, self.a_max,
                                      float(dt), out)
        self.q, self.dq = out[0], out[1]
        if not valid:
            self.non_finite_commands += 1
        if hit:
            self.limit_hits += 1
        return self.q

    def step_reference(self, qdot_cmd: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`step` in NumPy (the reference of the compiled kernel)."""
        self.dq = self.applied_velocity(qdot_cmd, dt)
        q = self.q + self.dq * dt
        clamped = np.minimum(np.maximum(q, self.q_min), self.q_max)
        hit = clamped != q
        if hit.any():
            self.limit_hits += 1
            self.dq = np.where(hit, 0.0, self.dq)
        self.q = clamped
        return self.q
