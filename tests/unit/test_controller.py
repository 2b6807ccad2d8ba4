"""Performance controller (paper Section 3.1, Eq. 5-8) and its closed loop (Section 5.1, Eq. 19)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from services.controller.ik import (
    PAPER_DAMPING,
    PerformanceController,
    PerformanceControllerConfig,
    damped_pseudo_inverse,
)
from shared.robot.model import RobotModel

#: A configuration away from singularities and joint limits (singular values of the positional
#: Jacobian 0.70, 0.69, 0.25; the small one is the radial direction, as everywhere on the FR3).
Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
DT = 1e-3


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel()


def _reference_qdot(model: RobotModel, q, p_des, pdot_des, gain, damping, k_p) -> np.ndarray:
    """Eq. 5-8 written out literally (explicit inverse, explicit J_null) as an oracle."""
    kin = model.compute(q)
    J = kin.ee_jacobian
    J_pinv = J.T @ np.linalg.inv(J @ J.T + damping * np.eye(3))  # Eq. 6
    J_null = np.eye(model.n) - J_pinv @ J  # Eq. 8
    W = np.diag(1.0 / (model.q_max - model.q_min))
    q_bar = 0.5 * (model.q_max + model.q_min)
    e_joint = W @ (q - q_bar)
    qdot_mid = -J_null @ (np.diag(np.broadcast_to(k_p, (model.n,))) @ e_joint)  # Eq. 7
    return J_pinv @ (pdot_des - gain * (kin.ee_position - p_des)) + qdot_mid  # Eq. 5


# -- Eq. 6 ----------------------------------------------------------------------------------------
def test_damped_pseudo_inverse_equals_eq6() -> None:
    rng = np.random.default_rng(1)
    for shape in [(3, 7), (2, 2), (6, 7), (3, 3)]:
        J = rng.normal(size=shape)
        for mu in (0.0, 1e-4, PAPER_DAMPING, 1.0):
            expected = J.T @ np.linalg.inv(J @ J.T + mu * np.eye(shape[0]))
            np.testing.assert_allclose(damped_pseudo_inverse(J, mu), expected, rtol=1e-10, atol=1e-12)


def test_damped_pseudo_inverse_default_is_the_papers_damping() -> None:
    J = np.random.default_rng(2).normal(size=(3, 7))
    np.testing.assert_array_equal(damped_pseudo_inverse(J), damped_pseudo_inverse(J, 0.01))


def test_damped_pseudo_inverse_tends_to_moore_penrose(model: RobotModel) -> None:
    rng = np.random.default_rng(3)
    for J in [model.compute(Q0).ee_jacobian, rng.normal(size=(3, 7))]:
        pinv = np.linalg.pinv(J)
        s_min = np.linalg.svd(J, compute_uv=False)[-1]
        errors = []
        for mu in (1e-2, 1e-4, 1e-6, 1e-8, 1e-10):
            err = np.linalg.norm(damped_pseudo_inverse(J, mu) - pinv, 2)
            # Per singular value: s/(s^2+mu) - 1/s = -mu / (s (s^2+mu)), so ||.|| <= mu / s_min^3.
            assert err <= mu / s_min**3 * (1 + 1e-6) + 1e-12
            errors.append(err)
        assert all(b < a for a, b in zip(errors, errors[1:]))  # monotone convergence
        assert errors[-1] < 1e-8
        # mu = 0 is the Moore-Penrose inverse itself (full row rank): the four Penrose conditions.
        X = damped_pseudo_inverse(J, 0.0)
        np.testing.assert_allclose(J @ X @ J, J, atol=1e-12)
        np.testing.assert_allclose(X @ J @ X, X, atol=1e-10)
        np.testing.assert_allclose((J @ X).T, J @ X, atol=1e-12)
        np.testing.assert_allclose((X @ J).T, X @ J, atol=1e-12)


def test_damped_task_map_shrinks_each_singular_direction(model: RobotModel) -> None:
    """J J^+ = U diag(s^2 / (s^2 + mu)) U^T: the identity behind the slower damped decay."""
    J = model.compute(Q0).ee_jacobian
    U, s, _ = np.linalg.svd(J)
    expected = U @ np.diag(s**2 / (s**2 + PAPER_DAMPING)) @ U.T
    np.testing.assert_allclose(J @ damped_pseudo_inverse(J), expected, atol=1e-12)


def test_damped_pseudo_inverse_is_bounded_at_a_singularity() -> None:
    J = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])  # rank 2
    X = damped_pseudo_inverse(J, PAPER_DAMPING)
    assert np.all(np.isfinite(X)) and np.linalg.norm(X, 2) <= 1 / (2 * math.sqrt(PAPER_DAMPING)) + 1e-12
    with pytest.raises(np.linalg.LinAlgError):
        damped_pseudo_inverse(J, 0.0)


@pytest.mark.parametrize(
    "J, damping, match",
    [
        (np.ones(3), 0.01, "2-D"),
        (np.array([[1.0, np.nan]]), 0.01, "non-finite"),
        (np.eye(3), -0.01, "damping"),
        (np.eye(3), math.nan, "damping"),
    ],
)
def test_damped_pseudo_inverse_rejects_bad_input(J, damping, match) -> None:
    with pytest.raises(ValueError, match=match):
        damped_pseudo_inverse(J, damping)


# -- Eq. 5, 7, 8 ----------------------------------------------------------------------------------
def test_controller_weights_come_from_the_model_limits(model: RobotModel) -> None:
    ctrl = PerformanceController(model)
    np.testing.assert_allclose(np.diag(ctrl.W), 1.0 / (model.q_max - model.q_min))
    np.testing.assert_allclose(ctrl.q_bar, 0.5 * (model.q_max + model.q_min))
    np.testing.assert_allclose(ctrl.q_bar, model.q_mid)
    np.testing.assert_allclose(ctrl.joint_error(model.q_max), 0.5)
    np.testing.assert_allclose(ctrl.joint_error(model.q_min), -0.5)
    np.testing.assert_allclose(ctrl.joint_error(model.q_mid), 0.0, atol=1e-15)


@pytest.mark.parametrize(
    "config",
    [
        PerformanceControllerConfig(),
        PerformanceControllerConfig(gain=5.0, damping=1e-3, null_space_gain=0.0),
        PerformanceControllerConfig(gain=0.7, null_space_gain=(0.5, 1.0, 1.5, 2.0, 0.0, 3.0, 0.1)),
    ],
)
def test_qdot_perf_equals_literal_eq5_to_8(model: RobotModel, config: PerformanceControllerConfig) -> None:
    ctrl = PerformanceController(model, config)
    rng = np.random.default_rng(4)
    for _ in range(50):
        q = model.random_configuration(rng, margin=0.05)
        p_des = model.compute(q).ee_position + rng.normal(scale=0.05, size=3)
        pdot_des = rng.normal(scale=0.1, size=3)
        expected = _reference_qdot(
            model, q, p_des, pdot_des, config.gain, config.damping, np.asarray(config.null_space_gain)
        )
        np.testing.assert_allclose(ctrl.qdot_perf(q, p_des, pdot_des), expected, rtol=1e-9, atol=1e-12)
        terms = ctrl.terms(q, p_des, pdot_des)
        np.testing.assert_allclose(terms.qdot, terms.qdot_task + terms.qdot_mid, atol=1e-15)
        np.testing.assert_allclose(terms.error, model.compute(q).ee_position - p_des, atol=1e-15)


def test_precomputed_kinematics_give_the_same_command(model: RobotModel) -> None:
    ctrl = PerformanceController(model)
    p_des, pdot_des = np.array([0.45, 0.05, 0.5]), np.array([0.0, 0.05, 0.0])
    kin = model.compute(Q0)
    np.testing.assert_array_equal(ctrl.qdot_perf(Q0, p_des, pdot_des, kin), ctrl.qdot_perf(Q0, p_des, pdot_des))


def test_qdot_perf_is_zero_on_target_at_mid_range(model: RobotModel) -> None:
    ctrl = PerformanceController(model)
    p = model.compute(model.q_mid).ee_position
    np.testing.assert_allclose(ctrl.qdot_perf(model.q_mid, p, np.zeros(3)), 0.0, atol=1e-15)


def test_null_space_projector_is_eq8(model: RobotModel) -> None:
    ctrl = PerformanceController(model)
    J = model.compute(Q0).ee_jacobian
    np.testing.assert_allclose(ctrl.null_space_projector(J), np.eye(7) - damped_pseudo_inverse(J) @ J, atol=1e-15)
    with pytest.raises(ValueError, match="J must have shape"):
        ctrl.null_space_projector(J[:2])


def test_null_space_term_does_not_move_the_end_effector(model: RobotModel) -> None:
    """J qdot_mid = 0 for an exact pseudo-inverse; with damping it is exactly the damping error.

    J J_null = J - J J^+ J = mu (J J^T + mu I)^-1 J, whose singular values are mu s / (s^2 + mu):
    the projection removes all but a fraction mu / (s_i^2 + mu) of the end-effector velocity the
    posture term would cause on its own (J K_p e_joint) -- at most 14 % along the FR3's weak
    radial direction (s ~ 0.25), ~2 % along the others (s ~ 0.7).
    """
    rng = np.random.default_rng(5)
    ctrl = PerformanceController(model)
    ratios = []
    for _ in range(200):
        q = model.random_configuration(rng, margin=0.1)
        kin = model.compute(q)
        J = kin.ee_jacobian
        terms = ctrl.terms(q, kin.ee_position, np.zeros(3), kin)
        r = ctrl.K_p * ctrl.joint_error(q)
        # 1) The residual is exactly the damping error term.
        residual = -PAPER_DAMPING * np.linalg.solve(J @ J.T + PAPER_DAMPING * np.eye(3), J @ r)
        np.testing.assert_allclose(J @ terms.qdot_mid, residual, atol=1e-13)
        # 2) It is bounded by mu / (s_min^2 + mu) of the unprojected end-effector velocity.
        s_min = np.linalg.svd(J, compute_uv=False)[-1]
        bound = PAPER_DAMPING / (s_min**2 + PAPER_DAMPING) * np.linalg.norm(J @ r)
        assert np.linalg.norm(J @ terms.qdot_mid) <= bound * (1 + 1e-9) + 1e-15
        ratios.append(np.linalg.norm(J @ terms.qdot_mid) / np.linalg.norm(terms.qdot_mid))
    # 3) Relative to the null-space motion itself it is small: the posture error is mostly in
    #    the 4-D null space, so ||J qdot_mid|| / ||qdot_mid|| has a median of ~2 % over random
    #    configurations and stays below 15 % (largest measured: ~10 %).
    assert np.median(ratios) < 0.05 and max(ratios) < 0.15
    # 4) Without damping (mu -> 0) the term is in the null space to rounding.
    exact = PerformanceController(model, PerformanceControllerConfig(damping=1e-12))
    kin = model.compute(Q0)
    qdot_mid = exact.terms(Q0, kin.ee_position, np.zeros(3), kin).qdot_mid
    assert np.linalg.norm(kin.ee_jacobian @ qdot_mid) < 1e-9 * np.linalg.norm(qdot_mid)
    assert np.linalg.norm(qdot_mid) > 0.05


def test_null_space_term_pulls_joints_to_mid_range(model: RobotModel) -> None:
    """Holding the end effector, Eq. 7 lowers V = 1/2 (q - q_bar)^T K_p W (q - q_bar).

    With g = K_p W (q - q_bar) the posture part gives Vdot = -g^T J_null g <= 0, since
    J_null = I - J^T (J J^T + mu I)^-1 J is symmetric with eigenvalues in (0, 1]. Joint 7 turns
    about the axis through the flange (its Jacobian column is zero), so it sees no task at all:
    q7 - q_bar7 decays exactly as (1 - K_p w_7 dt)^k.
    """
    ctrl = PerformanceController(model)
    q = Q0.copy()
    p_hold = model.compute(q).ee_position

    def V(q: np.ndarray) -> float:
        return 0.5 * float(np.sum(ctrl.K_p * np.diag(ctrl.W) * (q - ctrl.q_bar) ** 2))

    values = [V(q)]
    steps, dt = 2000, 2e-3
    for _ in range(steps):
        q = q + dt * ctrl.qdot_perf(q, p_hold, np.zeros(3))
        values.append(V(q))
    assert np.all(np.diff(values) <= 1e-12)
    assert values[-1] < 0.8 * values[0]  # measured 0.73 after 4 s
    np.testing.assert_allclose(model.compute(Q0).ee_jacobian[:, 6], 0.0, atol=1e-15)
    w7 = 1.0 / (model.q_max[6] - model.q_min[6])
    expected = ctrl.q_bar[6] + (Q0[6] - ctrl.q_bar[6]) * (1 - ctrl.K_p[6] * w7 * dt) ** steps
    assert q[6] == pytest.approx(expected, rel=1e-9)
    # ...while the end effector stays put up to the damping leak (a few mm, see above).
    assert np.linalg.norm(model.compute(q).ee_position - p_hold) < 0.01


# -- Eq. 19: closed-loop error decay ----------------------------------------------------------------
def _hold(p0: np.ndarray) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    return lambda t: (p0, np.zeros(3))


def _circle(p0: np.ndarray) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    """X-Y circle (r = 0.1 m, T = 8 s, 0.079 m/s) that passes through p0 at t = 0."""
    r, w = 0.1, 2 * math.pi / 8.0
    c = p0 - np.array([r, 0.0, 0.0])
    return lambda t: (
        c + r * np.array([math.cos(w * t), math.sin(w * t), 0.0]),
        r * w * np.array([-math.sin(w * t), math.cos(w * t), 0.0]),
    )


def _closed_loop(model, ctrl, target, e0, duration):
    """Explicit Euler of q += qdot_perf dt; returns times, errors p - p_d (k, 3) and per-step
    (smallest eigenvalue of J J^+, ||d||) with d = -mu (J J^T + mu I)^-1 (pdot_d + J K_p e_joint)
    the damping leak in  edot = -lambda J J^+ e + d."""
    q = Q0.copy()
    ts = np.arange(0.0, duration, DT)
    errors, m_min, leak = [], [], []
    for t in ts:
        p_d, pdot_d = target(t)
        p_d = p_d + e0
        kin = model.compute(q)
        J = kin.ee_jacobian
        errors.append(kin.ee_position - p_d)
        s = np.linalg.svd(J, compute_uv=False)
        m_min.append(s[-1] ** 2 / (s[-1] ** 2 + ctrl.damping))
        r = ctrl.K_p * ctrl.joint_error(q)
        leak.append(np.linalg.norm(ctrl.damping * np.linalg.solve(J @ J.T + ctrl.damping * np.eye(3), pdot_d + J @ r)))
        q = q + DT * ctrl.qdot_perf(q, p_d, pdot_d, kin)
    return ts, np.array(errors), np.array(m_min), np.array(leak)


def _fitted_rate(ts: np.ndarray, values: np.ndarray) -> float:
    """Least-squares slope of log(values) against t, negated: the exponential decay rate."""
    return -float(np.polyfit(ts, np.log(values), 1)[0])


E0 = np.array([0.03, -0.02, 0.02])  # 4.1 cm initial error, mixed direction


@pytest.mark.parametrize("gain", [2.0, 5.0])
@pytest.mark.parametrize("target", [_hold, _circle], ids=["hold", "circle"])
def test_eq19_error_decays_at_lambda(model: RobotModel, gain: float, target) -> None:
    """|e(t)| = e^{-lambda t} |e(0)| for the undamped pseudo-inverse Eq. 19 is derived for.

    Eq. 19 assumes J J^+ = I and J J_null = 0; damping 1e-6 (instead of 0.01) makes both hold
    to ~1e-5, with the default null-space gain still active. The fit runs over three time
    constants (e^-3: 4 cm -> 2 mm). Tolerance 2 %: explicit Euler at dt = 1 ms decays at
    -ln(1 - lambda dt) / dt = lambda (1 + lambda dt / 2 + ...), +0.1 % / +0.25 % for lambda 2 / 5,
    and J changes along the 4 cm path (first-order effects cancel); measured within 0.3 %.
    """
    ctrl = PerformanceController(model, PerformanceControllerConfig(gain=gain, damping=1e-6))
    p0 = model.compute(Q0).ee_position
    ts, errors, _, _ = _closed_loop(model, ctrl, target(p0), E0, 3.0 / gain)
    norms = np.linalg.norm(errors, axis=1)
    assert norms[0] == pytest.approx(np.linalg.norm(E0), abs=1e-12)
    rate = _fitted_rate(ts, norms)
    assert rate == pytest.approx(gain, rel=0.02), f"fitted {rate:.4f} vs lambda {gain}"
    # And pointwise: the whole curve is the exponential, not just its slope.
    np.testing.assert_allclose(norms, np.exp(-gain * ts) * norms[0], rtol=0.02)


@pytest.mark.parametrize("gain", [2.0, 5.0])
def test_damped_decay_rate_per_singular_direction(model: RobotModel, gain: float) -> None:
    """With the paper's damping each task direction decays at lambda s_i^2 / (s_i^2 + mu).

    Hold target and K_p = 0 make the leak d vanish, so edot = -lambda J J^+ e exactly. At Q0
    s = (0.70, 0.69, 0.25): rates 0.980, 0.979 and 0.864 lambda ("slightly slower": 2 % in two
    directions, 14 % along the weak radial one; no FR3 configuration has s_min above ~0.27, so
    >= 12 % there is unavoidable with mu = 0.01). The components along the left singular vectors
    at Q0 are fitted over three time constants; tolerance 2 % of the prediction (J rotates a
    little along the path; measured within 0.7 %). The norm of an error with equal components
    decays in between, ~0.93 lambda, i.e. within 10 % of lambda.
    """
    ctrl = PerformanceController(model, PerformanceControllerConfig(gain=gain, null_space_gain=0.0))
    kin = model.compute(Q0)
    U, s, _ = np.linalg.svd(kin.ee_jacobian)
    e0 = U @ np.array([0.02, 0.02, 0.02])
    ts, errors, _, _ = _closed_loop(model, ctrl, _hold(kin.ee_position), e0, 3.0 / gain)
    predicted = gain * s**2 / (s**2 + PAPER_DAMPING)
    components = np.abs(errors @ U)
    for i in range(3):
        rate = _fitted_rate(ts, components[:, i])
        assert rate == pytest.approx(predicted[i], rel=0.02), f"direction {i}: {rate:.4f} vs {predicted[i]:.4f}"
    rate = _fitted_rate(ts, np.linalg.norm(errors, axis=1))
    assert predicted.min() * 0.98 <= rate <= predicted.max() * 1.02
    assert rate == pytest.approx(gain, rel=0.10)


@pytest.mark.parametrize("gain", [2.0, 5.0])
@pytest.mark.parametrize("target", [_hold, _circle], ids=["hold", "circle"])
def test_damped_closed_loop_stays_inside_the_eq19_envelope(model: RobotModel, gain: float, target) -> None:
    """Default controller (mu = 0.01, K_p = 1): edot = -lambda J J^+ e + d (Eq. 20 with zeta = d).

    J J^+ is symmetric with eigenvalues >= m = s_min^2 / (s_min^2 + mu), so d|e|/dt <= -a |e| + |d|
    with a = lambda min_t m(t), and by Gronwall
        |e(t)| <= e^{-a t} |e(0)| + (max |d| / a) (1 - e^{-a t}).
    The exponential decays at a >= 0.85 lambda here; the bounded leak (feed-forward and posture
    term through the damping) leaves a floor of a few mm. Slack: 1e-5 m for the Euler step.
    """
    ctrl = PerformanceController(model, PerformanceControllerConfig(gain=gain))
    p0 = model.compute(Q0).ee_position
    ts, errors, m_min, leak = _closed_loop(model, ctrl, target(p0), E0, 1.5)
    a = gain * m_min.min()
    assert a >= 0.85 * gain
    envelope = np.exp(-a * ts) * np.linalg.norm(E0) + leak.max() / a * (1 - np.exp(-a * ts))
    norms = np.linalg.norm(errors, axis=1)
    assert np.all(norms <= envelope + 1e-5), f"worst excess {np.max(norms - envelope):.2e} m"
    assert norms[-1] < 0.25 * norms[0]
    assert leak.max() / a < 0.015  # the guaranteed floor: about 1 cm at worst (circle, lambda 2)


# -- validation -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gain": 0.0}, "gain"),
        ({"gain": -1.0}, "gain"),
        ({"gain": math.nan}, "gain"),
        ({"gain": math.inf}, "gain"),
        ({"gain": "2"}, "gain"),
        ({"gain": True}, "gain"),
        ({"damping": 0.0}, "damping"),
        ({"damping": -0.01}, "damping"),
        ({"null_space_gain": -1.0}, "null_space_gain"),
        ({"null_space_gain": (1.0, 2.0)}, "null_space_gain"),
        ({"null_space_gain": ((1.0,) * 7,)}, "null_space_gain"),
        ({"null_space_gain": "x"}, "null_space_gain"),
        ({"null_space_gain": (1.0,) * 6 + (math.nan,)}, "null_space_gain"),
    ],
)
def test_bad_config_raises_naming_the_field(model: RobotModel, kwargs: dict, match: str) -> None:
    config = PerformanceControllerConfig(**kwargs)
    with pytest.raises(ValueError, match=match):
        config.validate(model.n)
    with pytest.raises(ValueError, match=match):
        PerformanceController(model, config)


def test_config_from_mapping() -> None:
    cfg = PerformanceControllerConfig.from_config({"gain": 3.0, "null_space_gain": [1, 2, 3, 4, 5, 6, 7]})
    assert cfg.gain == 3.0 and cfg.damping == PAPER_DAMPING and cfg.null_space_gain == (1, 2, 3, 4, 5, 6, 7)
    assert PerformanceControllerConfig.from_config(None) == PerformanceControllerConfig()
    with pytest.raises(ValueError, match="unknown"):
        PerformanceControllerConfig.from_config({"lambda": 2.0})
    with pytest.raises(ValueError, match="gain"):
        PerformanceControllerConfig.from_config({"gain": -2.0})


def test_defaults() -> None:
    cfg = PerformanceControllerConfig()
    assert (cfg.gain, cfg.damping, cfg.null_space_gain) == (2.0, 0.01, 1.0)
    cfg.validate()


@pytest.mark.parametrize(
    "arg, value, match",
    [
        ("q", np.full(7, np.nan), "q contains non-finite"),
        ("q", np.r_[Q0[:6], np.inf], "q contains non-finite"),
        ("q", Q0[:6], r"q must have shape \(7,\)"),
        ("q", Q0.reshape(1, 7), r"q must have shape \(7,\)"),
        ("p_des", np.array([0.4, 0.0]), r"p_des must have shape \(3,\)"),
        ("p_des", np.array([0.4, np.nan, 0.5]), "p_des contains non-finite"),
        ("pdot_des", np.zeros(4), r"pdot_des must have shape \(3,\)"),
        ("pdot_des", np.array([np.inf, 0.0, 0.0]), "pdot_des contains non-finite"),
        ("pdot_des", "fast", "pdot_des"),
    ],
)
def test_bad_inputs_raise_naming_the_argument(model: RobotModel, arg: str, value, match: str) -> None:
    ctrl = PerformanceController(model)
    args = {"q": Q0, "p_des": np.array([0.45, 0.0, 0.5]), "pdot_des": np.zeros(3)}
    args[arg] = value
    with pytest.raises(ValueError, match=match):
        ctrl.qdot_perf(**args)


def test_stale_kinematics_are_rejected(model: RobotModel) -> None:
    ctrl = PerformanceController(model)
    kin = model.compute(Q0)
    with pytest.raises(ValueError, match="kin was computed at a different q"):
        ctrl.qdot_perf(Q0 + 0.01, np.array([0.45, 0.0, 0.5]), np.zeros(3), kin)
