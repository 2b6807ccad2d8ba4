"""The one motion-shaping stage: target joint velocity -> 1 kHz jerk-limited command stream.

Every backend (sim, franky, pylibfranka) receives exactly this stage's output, and this is the
only place the bridge enforces the FR3's motion limits. Per joint and per period ``dt``:

1. **Target.** The fresh ``qdot_safe`` (or zero when there is none, it is stale, or the bridge
   is stopping), clipped to the configured velocity limit and to libfranka's
   position-dependent limits (``shared.robot.limits``, ``rate_limiting.h``), both less
   ``velocity_margin``. The position-dependent box is evaluated at the joint's *predicted stop
   position* (``q + stop_distance(v, a)``, ``shared.robot.braking``), not at ``q``: a joint that
   races towards a limit is asked to slow down while it can still do so within the limits, so
   the shaped velocity stays inside the box that shrinks under it. Beyond a software joint
   limit the box allows only motion back inside.
2. **Profile.** ruckig's velocity interface (``ControlInterface.Velocity``) moves the current
   ``(v, a)`` towards ``(target, 0)`` in minimum time under ``a_max`` and ``j_max``, one joint
   independently of the others (``Synchronization.No``: each joint reaches its target, and
   brakes, as fast as it can, which is what the per-joint braking model and the safety
   filter's per-joint acceleration window assume). ruckig replans from the current state every
   period, so a target that jumps, reverses or vanishes still gives a stream whose
   acceleration never exceeds ``a_max`` and whose jerk never exceeds ``j_max``, starting and
   ending at zero velocity and acceleration. A stop (target zero) is the minimum-time braking
   profile of ``shared.robot.braking`` (the tests check ruckig and that model agree).

Why ruckig: it is the jerk-limited online generator franky itself runs on the robot's 1 kHz
loop, it is time-optimal and replans from any state, and one update of seven joints costs a
few microseconds here (``hcbf bench bridge``). Should it ever return an error or a non-finite
value, the stage falls back to the analytic braking profile towards zero (counted in
``fallbacks``): never a jump, never a non-finite command.

Cost per period (issue 13): everything around the ruckig call is compiled
(``shared.robot.kernels``, the NumPy reference's operations in the same order, bit for bit the
same numbers): ``shaping_target`` (the target's check, the box of step 1 by ``shaping_bounds``,
the clip, the hold test) before it and ``shaping_settle`` (the arrival snap, the integration
of ``position``, the sample's arrays) after it. A period that is already at its target with
zero acceleration is *held* without calling ruckig (ruckig would return that very state; the
arrival snap makes it exact). ``step_reference`` is the NumPy path; both are checked against it
(``use_kernels = False``, ``hold_fast_path = False``) bit for bit in
``tests/unit/test_shaping.py``, a failing ruckig included. The box is still evaluated every
period, so a target that the shrinking box cuts is never held. A period with ruckig costs
~30 us here (was ~77 us with the NumPy around it).

``position`` integrates the commanded velocity (libfranka's ``q_d``: the robot checks its
velocity limits against it), starting from the measured position at :meth:`reset`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import ruckig

from shared.robot import braking, kernels, limits

__all__ = ["MotionShaper", "ShapedSample", "ShapingLimits"]


@dataclass(frozen=True)
class ShapingLimits:
    """Per-joint limits of the shaped stream (rad/s, rad/s^2, rad/s^3)."""

    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    #: Subtracted from every velocity bound (constant and position-dependent) so float noise
    #: and libfranka's own ``kLimitEps`` never make an exactly-at-the-limit command a reflex.
    velocity_margin: float = 0.01
    #: Apply libfranka's position-dependent velocity limits and the software joint limits.
    position_limits: bool = True

    @classmethod
    def fr3(
        cls,
        max_acceleration: float = limits.A_MAX[0],
        max_jerk: float = limits.J_MAX[0],
        velocity_scale: float = 1.0,
        velocity_margin: float = 0.01,
    ) -> ShapingLimits:
        """FR3 limits, optionally lower (never higher: ``ValueError`` naming the limit)."""
        if not (np.isfinite(max_acceleration) and 0 < max_acceleration <= limits.A_MAX.min()):
            raise ValueError(f"max_acceleration must be in (0, {limits.A_MAX.min():g}] rad/s^2, got {max_acceleration}")
        if not (np.isfinite(max_jerk) and 0 < max_jerk <= limits.J_MAX.min()):
            raise ValueError(f"max_jerk must be in (0, {limits.J_MAX.min():g}] rad/s^3, got {max_jerk}")
        if not (np.isfinite(velocity_scale) and 0 < velocity_scale <= 1):
            raise ValueError(f"velocity_scale must be in (0, 1], got {velocity_scale}")
        return cls(
            v_max=limits.V_MAX * velocity_scale,
            a_max=np.full(limits.N_JOINTS, float(max_acceleration)),
            j_max=np.full(limits.N_JOINTS, float(max_jerk)),
            velocity_margin=float(velocity_margin),
        )

    def full_speed_stop_time(self) -> float:
        """Seconds the fastest stop from the top speed of the fastest joint takes."""
        return float(np.max(braking.stop_time(self.v_max, 0.0, self.a_max, self.j_max)))


class ShapedSample(NamedTuple):
    """One period of the shaped stream (its own arrays, not the shaper's). A named tuple: a
    frozen dataclass's ``__init__`` costs ~9 us here, at 1 kHz."""

    velocity: np.ndarray  # the command for this period (rad/s)
    acceleration: np.ndarray  # rad/s^2
    position: np.ndarray  # integrated command position, libfranka's q_d (rad)
    target: np.ndarray  # the (clipped) target it moves towards


class MotionShaper:
    """Jerk-limited velocity stream at ``1 / dt`` towards the latest target (module docstring)."""

    def __init__(self, shaping: ShapingLimits, dt: float = limits.CONTROL_PERIOD) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.limits = shaping
        self.n = int(np.shape(shaping.v_max)[0])
        self.dt = float(dt)
        n = self.n
        self._v_max = np.asarray(shaping.v_max, dtype=float)
        self._a_max = np.asarray(shaping.a_max, dtype=float)
        self._j_max = np.asarray(shaping.j_max, dtype=float)
        for name, value in (("a_max", self._a_max), ("j_max", self._j_max)):
            # Checked once here (the braking model checks it on every call; the kernel does not).
            if value.shape != (n,) or not (np.all(np.isfinite(value)) and np.all(value > 0)):
                raise ValueError(f"{name} must be {n} finite values > 0, got {value!r}")
        self._otg = ruckig.Ruckig(n, self.dt)
        self._inp = ruckig.InputParameter(n)
        self._out = ruckig.OutputParameter(n)
        self._inp.control_interface = ruckig.ControlInterface.Velocity
        self._inp.synchronization = ruckig.Synchronization.No
        self._inp.max_velocity = (self._v_max + 1.0).tolist()  # unused by the velocity interface
        self._inp.max_acceleration = self._a_max.tolist()
        self._inp.max_jerk = self._j_max.tolist()
        self._inp.target_acceleration = [0.0] * n
        self.velocity = np.zeros(n)
        self.acceleration = np.zeros(n)
        self.position = np.zeros(n)
        self._zero = np.zeros(n)
        #: Periods in which ruckig failed and the analytic braking profile was used instead.
        self.fallbacks = 0
        self.steps = 0
        #: Periods that held the state (already at the target, acceleration zero: no ruckig call).
        self.holds = 0
        #: The compiled ``target_bounds`` (``shared.robot.kernels.shaping_bounds``, the same
        #: numbers as the NumPy reference, ~2 us instead of ~100 us); False: the reference.
        self.use_kernels = kernels.ENABLED
        #: Skip ruckig when the state already is the target (the result is that same state).
        self.hold_fast_path = True
        if self.use_kernels:
            self._warm_up()  # compile (or load the cache) now, not in the first period

    def _warm_up(self) -> None:
        zero = np.zeros(self.n)
        self.target_bounds()
        kernels.shaping_target(zero, zero, zero, zero, self._a_max, self._j_max, self._v_max, 0.0, True,
                               limits.Q_MIN, limits.Q_MAX, limits.V_MAX, limits._RL_LOWER_STOP,
                               limits._RL_UPPER_STOP, limits._RL_OFFSET, limits._RL_GAIN, np.empty(self.n))
        kernels.shaping_settle(zero, zero, zero, zero, self.dt, np.empty((7, self.n)))
        kernels.finite(zero)

    def reset(self, q: np.ndarray, velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None) -> None:
        """Restart from the measured position ``q`` (at rest unless ``velocity`` is given)."""
        q = np.array(q, dtype=float)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"reset position must be {self.n} finite angles, got {q!r}")
        self.position = q
        self.velocity = self._zero.copy() if velocity is None else np.clip(np.array(velocity, float), -self._v_max, self._v_max)
        self.acceleration = (
            self._zero.copy() if acceleration is None else np.clip(np.array(acceleration, float), -self._a_max, self._a_max)
        )
        if not (np.all(np.isfinite(self.velocity)) and np.all(np.isfinite(self.acceleration))):
            raise ValueError("reset velocity/acceleration must be finite")

    # -- queries ---------------------------------------------------------------------------
    @property
    def at_rest(self) -> bool:
        return not (self.velocity.any() or self.acceleration.any())

    def time_to_rest(self) -> float:
        """Seconds of the fastest stop from the current state (slowest joint)."""
        return float(np.max(braking.stop_time(self.velocity, self.acceleration, self._a_max, self._j_max)))

    def target_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The velocity box a target is clipped to this period (see the module docstring)."""
        if self.use_kernels:
            return kernels.shaping_bounds(
                self.position, self.velocity, self.acceleration, self._a_max, self._j_max, self._v_max,
                float(self.limits.velocity_margin), bool(self.limits.position_limits), limits.Q_MIN, limits.Q_MAX,
                limits.V_MAX, limits._RL_LOWER_STOP, limits._RL_UPPER_STOP, limits._RL_OFFSET, limits._RL_GAIN,
            )
        return self.target_bounds_reference()

    def target_bounds_reference(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`target_bounds` in NumPy (``shared.robot.braking``, ``shared.robot.limits``)."""
        margin = self.limits.velocity_margin
        hi = np.maximum(0.0, self._v_max - margin)
        lo = -hi
        if self.limits.position_limits:
            q_stop = self.position + braking.stop_distance(self.velocity, self.acceleration, self._a_max, self._j_max)
            rl_lo, rl_hi = limits.position_dependent_velocity_limits(q_stop)
            hi = np.minimum(hi, np.maximum(0.0, rl_hi - margin))
            lo = np.maximum(lo, np.minimum(0.0, rl_lo + margin))
            hi = np.where(q_stop >= limits.Q_MAX, 0.0, hi)
            lo = np.where(q_stop <= limits.Q_MIN, 0.0, lo)
        return lo, hi

    # -- the period ------------------------------------------------------------------------
    def step(self, target: np.ndarray | None) -> ShapedSample:
        """Advance one period towards ``target`` (``None``, wrong shape or non-finite: zero)."""
        if not self.use_kernels:
            return self.step_reference(target)
        t_in = self._zero if target is None else np.asarray(target, dtype=float)
        # A decoded (read-only) or strided command is copied: one compiled signature.
        t_in = self._zero if t_in.shape != (self.n,) else kernels.owned(t_in)
        t = np.empty(self.n)
        lim = self.limits
        hold, _ = kernels.shaping_target(
            t_in, self.position, self.velocity, self.acceleration, self._a_max, self._j_max, self._v_max,
            float(lim.velocity_margin), bool(lim.position_limits), limits.Q_MIN, limits.Q_MAX,
            limits.V_MAX, limits._RL_LOWER_STOP, limits._RL_UPPER_STOP, limits._RL_OFFSET, limits._RL_GAIN, t,
        )
        if self.hold_fast_path and hold:
            self.holds += 1
            v, a = t, self._zero  # settled below to exactly (t, 0), as in the reference
        else:
            v, a, t = self._profile(t)
        out = np.empty((7, self.n))
        kernels.shaping_settle(v, a, t, self.position, self.dt, out)
        self.velocity, self.acceleration, self.position = out[0], out[1], out[2]
        self.steps += 1
        return ShapedSample(out[3], out[4], out[5], out[6])

    def _profile(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ruckig's next ``(v, a)`` towards ``t``, or the braking profile's towards zero (then
        ``t`` is zero) when ruckig fails or returns a non-finite value; float64 arrays."""
        inp = self._inp
        inp.current_position = self.position.tolist()
        inp.current_velocity = self.velocity.tolist()
        inp.current_acceleration = self.acceleration.tolist()
        inp.target_velocity = t.tolist()
        try:
            result = self._otg.update(inp, self._out)
            ok = result in (ruckig.Result.Working, ruckig.Result.Finished)
            v = np.array(self._out.new_velocity, dtype=float)
            a = np.array(self._out.new_acceleration, dtype=float)
        except Exception:  # ruckig raises for invalid input; never let that stop the stream
            ok = False
        if ok and kernels.finite(v) and kernels.finite(a):
            return v, a, t
        self.fallbacks += 1
        profile = braking.stop_profile(self.velocity, self.acceleration, self._a_max, self._j_max)
        _, v, a = profile.evaluate(self.dt)
        return np.array(v, dtype=float), np.array(a, dtype=float), self._zero.copy()

    def step_reference(self, target: np.ndarray | None) -> ShapedSample:
        """:meth:`step` in NumPy around ruckig (the reference the kernels are tested against)."""
        t = self._zero if target is None else np.asarray(target, dtype=float)
        if t.shape != (self.n,) or not np.isfinite(t).all():
            t = self._zero
        lo, hi = self.target_bounds()
        t = np.minimum(np.maximum(t, lo), hi)  # np.clip's values, without its dispatch
        if self.hold_fast_path and not self.acceleration.any() and bool((t == self.velocity).all()):
            # Already at the target with zero acceleration: ruckig's answer (after the snap
            # below) is exactly this state, so hold it without asking (tests/unit/test_shaping.py
            # checks the two paths give the same stream, bit for bit).
            v = t
            a = np.zeros(self.n)
            self.holds += 1
            self.position = self.position + v * self.dt
            self.velocity, self.acceleration = v, a
            self.steps += 1
            return ShapedSample(v.copy(), a.copy(), self.position.copy(), t.copy())
        v, a, t = self._profile(t)  # ruckig, or the braking profile (then t is zero)
        # Snap exact arrival (ruckig leaves ~1e-16 residues): "at rest" means exactly zero.
        arrived = (np.abs(v - t) < 1e-12) & (np.abs(a) < 1e-9)
        v = np.where(arrived, t, v)
        a = np.where(arrived, 0.0, a)
        # Integrate the command as the robot does (q_d += dq_c dt: velocities are held per period).
        self.position = self.position + v * self.dt
        self.velocity, self.acceleration = v, a
        self.steps += 1
        return ShapedSample(v.copy(), a.copy(), self.position.copy(), t.copy())
