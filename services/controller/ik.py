"""Performance controller: resolved-rate inverse kinematics with a mid-range null-space term.

This is the first layer of the hierarchy (paper Section 3.1). It knows nothing about the
person; it only makes the end effector follow the task trajectory. The safety filter
(``services.safety``) then minimally modifies its output.

Eq. 5 (task tracking plus null-space posture term)::

    qdot_perf = J_ee^+ (pdot_d - lambda (p_actual - p_d)) + qdot_mid,      lambda > 0

Eq. 6 (damped pseudo-inverse of the 3 x n positional Jacobian, damping mu = 0.01)::

    J_ee^+ = J_ee^T (J_ee J_ee^T + mu I)^-1

Eq. 7 (pull the joints towards mid-range, inside the null space of the task)::

    qdot_mid = -J_null (K_p^joint e_joint),   e_joint = W (q - q_bar)
    W = diag(1 / (q_ub - q_lb)),              q_bar = (q_ub + q_lb) / 2

Eq. 8 (null-space projector)::

    J_null = I - J_ee^+ J_ee

Closed loop (Section 5.1, Eq. 18-19): with ``e = p_d - p`` and ``pdot = J qdot``,
``edot = pdot_d - J J^+ (pdot_d + lambda e) - J qdot_mid``. For an exact pseudo-inverse
``J J^+ = I`` and ``J J_null = 0``, so ``edot + lambda e = 0`` and ``|e(t)| = e^{-lambda t}|e(0)|``.
With the damping, ``J J^+ = U diag(s_i^2 / (s_i^2 + mu)) U^T`` (``s_i`` the singular values of
``J``): each task direction converges at ``lambda s_i^2 / (s_i^2 + mu)``, slightly below lambda
away from singularities, and a small residual ``mu (J J^T + mu I)^-1 (pdot_d + J K_p e_joint)``
leaks into the error. That is the price of bounded joint speeds near singularities.

Everything here is pure numpy on top of ``shared.robot.model``: no transport, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.config_fields import FieldError, bounded, check_bounds
from shared.robot.model import Kinematics, RobotModel

#: The damping of Eq. 6 ("+ 0.01 I").
PAPER_DAMPING = 0.01


@dataclass
class PerformanceControllerConfig:
    """Gains of Eq. 5-7.

    ``gain`` (lambda, 1/s): the task-space error decays as ``e^{-lambda t}`` (Eq. 19). The paper
    gives no value; 2.0 s^-1 is a 0.5 s time constant: a 5 cm error asks for 0.1 m/s of
    correction (0.4 m/s to return from a 20 cm avoidance detour), far below the FR3's joint and
    Cartesian speed limits, so the return to the task after the person leaves stays gentle.
    ``lambda dt`` = 0.002 at 1 kHz and 0.033 at the paper's 60 Hz cycle, so the sampled loop
    behaves like Eq. 19. The feed-forward ``pdot_d`` does most of the tracking; what is left
    is the damping leak (module docstring), which scales with 1/lambda: measured on the default
    Table 1 trajectories at lambda = 2, ~5 mm steady offset and at most ~14 mm (square corners);
    lambda = 5 halves that at 2.5x the correction speeds.

    ``damping`` (mu, m^2): the ``0.01 I`` of Eq. 6. Must be > 0 so ``J J^T + mu I`` stays
    invertible at singularities.

    ``null_space_gain`` (K_p^joint, rad/s): scalar or one value per joint, >= 0 (0 disables the
    posture term). ``e_joint = W (q - q_bar)`` is dimensionless and lies in [-0.5, 0.5] inside
    the limits, so K_p = 1 asks for at most 0.5 rad/s per joint before the projection: a drift
    towards mid-range with time constants (q_ub - q_lb) / K_p = 3-6 s. Through the damping a
    fraction of it reaches the end effector (``mu (J J^T + mu I)^-1 J K_p e_joint``): a hold
    offset of ~5 mm at lambda = 2 from the test configuration, proportional to K_p / lambda.
    """

    gain: float = bounded(2.0, gt=0.0, unit="1/s", note="(lambda)")
    damping: float = bounded(PAPER_DAMPING, gt=0.0, unit="m^2", note="(mu)")
    null_space_gain: float | tuple[float, ...] = 1.0  # checked below: a number or one per joint, >= 0

    def validate(self, n: int | None = None) -> None:
        """Raise :class:`FieldError` naming the first bad field (``n``: joint count, if known)."""
        check_bounds(self, "controller.")
        try:
            k = np.asarray(self.null_space_gain, dtype=float)
        except (TypeError, ValueError):
            raise FieldError(
                "null_space_gain",
                f"null_space_gain must be a number or one number per joint, got {self.null_space_gain!r}",
                "controller.",
            ) from None
        if k.ndim > 1 or (k.ndim == 1 and n is not None and k.shape != (n,)):
            raise FieldError(
                "null_space_gain", f"null_space_gain must be a scalar or have shape ({n},), got shape {k.shape}",
                "controller.",
            )
        if not np.all(np.isfinite(k)) or np.any(k < 0):
            raise FieldError(
                "null_space_gain", f"null_space_gain must be finite and >= 0, got {self.null_space_gain!r}",
                "controller.",
            )

    @classmethod
    def from_config(cls, cfg: dict | None) -> "PerformanceControllerConfig":
        """Build from a config mapping (keys: gain, damping, null_space_gain) and validate."""
        cfg = dict(cfg or {})
        unknown = set(cfg) - {"gain", "damping", "null_space_gain"}
        if unknown:
            raise ValueError(f"controller: unknown field(s) {sorted(unknown)}")
        k = cfg.get("null_space_gain", cls.null_space_gain)
        if isinstance(k, (list, tuple)):
            k = tuple(k)
        out = cls(gain=cfg.get("gain", cls.gain), damping=cfg.get("damping", cls.damping), null_space_gain=k)
        out.validate()
        return out


@dataclass(frozen=True)
class PerformanceTerms:
    """The pieces of Eq. 5 at one instant (for logging and tests)."""

    qdot: np.ndarray  # (n,) qdot_perf = qdot_task + qdot_mid
    qdot_task: np.ndarray  # (n,) J^+ (pdot_d - lambda (p - p_d))
    qdot_mid: np.ndarray  # (n,) Eq. 7
    error: np.ndarray  # (3,) p_actual - p_d (m)


def _is_real(x: object) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def damped_pseudo_inverse(J: np.ndarray, damping: float = PAPER_DAMPING) -> np.ndarray:
    """Eq. 6: ``J^+ = J^T (J J^T + damping I)^-1`` for a (k, n) matrix ``J``; returns (n, k).

    ``J J^T + damping I`` is symmetric, so ``J^T A^-1 = (A^-1 J)^T``: one ``solve`` with the k x k
    system, no explicit inverse. ``damping = 0`` gives the right Moore-Penrose inverse of a
    full-row-rank ``J`` (and fails with ``LinAlgError`` if ``J`` loses rank).
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 2:
        raise ValueError(f"J must be a 2-D matrix, got shape {J.shape}")
    if not np.all(np.isfinite(J)):
        raise ValueError("J contains non-finite values")
    if not _is_real(damping) or not np.isfinite(damping) or damping < 0:
        raise ValueError(f"damping must be a finite number >= 0, got {damping!r}")
    A = J @ J.T
    A[np.diag_indices_from(A)] += damping
    return np.linalg.solve(A, J).T


def _vector(name: str, value: object, n: int) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {n} numbers, got {value!r}") from None
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains non-finite values: {v}")
    return v


class PerformanceController:
    """Eq. 5-8 for one robot model. Stateless between calls; cheap to call at 1 kHz."""

    def __init__(self, model: RobotModel, config: PerformanceControllerConfig | None = None) -> None:
        self.model = model
        self.config = PerformanceControllerConfig() if config is None else config
        self.config.validate(model.n)
        self.n = model.n
        span = np.asarray(model.q_max, dtype=float) - np.asarray(model.q_min, dtype=float)
        if not np.all(np.isfinite(span)) or np.any(span <= 0):
            raise ValueError("model joint limits must be finite with q_max > q_min for W = diag(1/(q_max - q_min))")
        self.W = np.diag(1.0 / span)  # Eq. 7
        self._w = 1.0 / span  # its diagonal, used in the hot path
        self.q_bar = 0.5 * (np.asarray(model.q_max, dtype=float) + np.asarray(model.q_min, dtype=float))
        self.gain = float(self.config.gain)
        self.damping = float(self.config.damping)
        self.K_p = np.broadcast_to(np.asarray(self.config.null_space_gain, dtype=float), (self.n,)).copy()

    def joint_error(self, q: np.ndarray) -> np.ndarray:
        """``e_joint = W (q - q_bar)`` (dimensionless, in [-0.5, 0.5] inside the limits)."""
        return self._w * (_vector("q", q, self.n) - self.q_bar)

    def terms(
        self,
        q: np.ndarray,
        p_des: np.ndarray,
        pdot_des: np.ndarray,
        kin: Kinematics | None = None,
    ) -> PerformanceTerms:
        """Eq. 5-8 term by term. ``kin`` must be ``model.compute(q)`` if given (saves one pass)."""
        q = _vector("q", q, self.n)
        p_des = _vector("p_des", p_des, 3)
        pdot_des = _vector("pdot_des", pdot_des, 3)
        if kin is None:
            kin = self.model.compute(q)
        else:
            if kin.ee_jacobian.shape != (3, self.n) or kin.ee_position.shape != (3,):
                raise ValueError(
                    f"kin: expected ee_position (3,) and ee_jacobian (3, {self.n}), "
                    f"got {kin.ee_position.shape} and {kin.ee_jacobian.shape}"
                )
            if not np.array_equal(np.asarray(kin.q), q):
                raise ValueError("kin was computed at a different q than the one given")
        J = kin.ee_jacobian
        J_pinv = damped_pseudo_inverse(J, self.damping)  # Eq. 6
        error = kin.ee_position - p_des  # p_actual - p_d
        qdot_task = J_pinv @ (pdot_des - self.gain * error)  # first term of Eq. 5
        # Eq. 7-8: qdot_mid = -(I - J^+ J) K_p W (q - q_bar), applied without forming J_null.
        r = self.K_p * (self._w * (q - self.q_bar))
        qdot_mid = -(r - J_pinv @ (J @ r))
        return PerformanceTerms(qdot=qdot_task + qdot_mid, qdot_task=qdot_task, qdot_mid=qdot_mid, error=error)

    def qdot_perf(
        self,
        q: np.ndarray,
        p_des: np.ndarray,
        pdot_des: np.ndarray,
        kin: Kinematics | None = None,
    ) -> np.ndarray:
        """Eq. 5: joint velocity (n,) that drives the end effector along ``(p_des, pdot_des)``."""
        return self.terms(q, p_des, pdot_des, kin).qdot

    def null_space_projector(self, J: np.ndarray) -> np.ndarray:
        """Eq. 8: ``J_null = I - J^+ J`` (n, n) for a positional Jacobian ``J`` (3, n)."""
        J = np.asarray(J, dtype=float)
        if J.shape != (3, self.n):
            raise ValueError(f"J must have shape (3, {self.n}), got {J.shape}")
        return np.eye(self.n) - damped_pseudo_inverse(J, self.damping) @ J
