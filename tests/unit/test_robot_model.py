"""FR3 robot model (shared/robot): kinematics against the DH reference, Jacobians, spheres, limits."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pinocchio as pin
import pytest

from shared.robot import dh, limits
from shared.robot.model import (
    DEFAULT_LINK_RADII,
    FR3_URDF,
    RobotModel,
    SphereSpec,
    fr3_link_spheres,
    spheres_from_config,
)

FRAMES = [f"fr3_link{i}" for i in range(1, 8)] + ["fr3_flange"]


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel()


def _configs(model: RobotModel, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([model.random_configuration(rng) for _ in range(count)])


# -- forward kinematics -------------------------------------------------------------------------
def test_model_dimensions_and_limits_come_from_the_urdf(model: RobotModel) -> None:
    assert model.n == 7 and model.model.nq == 7
    np.testing.assert_array_equal(model.q_min, limits.Q_MIN)
    np.testing.assert_array_equal(model.q_max, limits.Q_MAX)
    np.testing.assert_array_equal(model.v_max, limits.V_MAX)
    np.testing.assert_array_equal(model.q_mid, 0.5 * (limits.Q_MIN + limits.Q_MAX))
    assert model.fr3_rate_limits


def test_forward_kinematics_matches_the_dh_chain(model: RobotModel) -> None:
    """Pinocchio on the URDF == Craig DH chaining, positions and rotations, 200 configurations."""
    frame_ids = [model.model.getFrameId(name) for name in FRAMES]
    for q in _configs(model, 200, seed=10):
        poses = dh.dh_forward(q)
        assert len(poses) == 8
        for name, fid, T in zip(FRAMES, frame_ids, poses):
            np.testing.assert_allclose(model.frame_position(q, name), T[:3, 3], atol=1e-9, err_msg=name)
            # frame_position ran framesForwardKinematics, so oMf holds every frame at this q.
            oMf = model.data.oMf[fid]
            np.testing.assert_allclose(oMf.translation, T[:3, 3], atol=1e-9, err_msg=name)
            np.testing.assert_allclose(oMf.rotation, T[:3, :3], atol=1e-9, err_msg=name)
        np.testing.assert_allclose(model.compute(q).ee_position, poses[-1][:3, 3], atol=1e-9)


def test_dh_home_pose_by_hand() -> None:
    """q = 0: the FR3 stands straight up with the elbow offsets (a4 = 0.0825, a5 = -0.0825,
    a7 = 0.088) along x; the flange points down, 0.107 below frame 7."""
    poses = dh.dh_forward(np.zeros(7))
    np.testing.assert_allclose(poses[0][:3, 3], [0.0, 0.0, 0.333], atol=1e-12)
    np.testing.assert_allclose(poses[2][:3, 3], [0.0, 0.0, 0.649], atol=1e-12)
    np.testing.assert_allclose(poses[3][:3, 3], [0.0825, 0.0, 0.649], atol=1e-12)
    np.testing.assert_allclose(poses[4][:3, 3], [0.0, 0.0, 1.033], atol=1e-12)
    np.testing.assert_allclose(poses[6][:3, 3], [0.088, 0.0, 1.033], atol=1e-12)
    np.testing.assert_allclose(poses[7][:3, 3], [0.088, 0.0, 0.926], atol=1e-12)
    np.testing.assert_allclose(poses[7][:3, 2], [0.0, 0.0, -1.0], atol=1e-12)


def test_committed_urdf_is_the_generated_one() -> None:
    """A change to the DH generator must come with the regenerated fr3.urdf
    (``python -m shared.robot.dh > shared/robot/fr3.urdf``)."""
    assert FR3_URDF.read_text() == dh.urdf()


# -- Jacobians ----------------------------------------------------------------------------------
def _finite_difference(f, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of f (any shape) with respect to q: result shape f.shape + (n,)."""
    cols = []
    for i in range(q.size):
        dq = np.zeros_like(q)
        dq[i] = h
        cols.append((f(q + dq) - f(q - dq)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_jacobians_match_finite_differences(model: RobotModel) -> None:
    """Central differences, step 1e-6: truncation h^2 |p'''| ~ 1e-12 (link lengths < 1.2 m),
    rounding eps |p| / h ~ 1e-10; tolerance 1e-7."""
    for q in _configs(model, 20, seed=11):
        kin = model.compute(q)
        fd_spheres = _finite_difference(lambda x: model.compute(x).sphere_positions, q)
        fd_ee = _finite_difference(lambda x: model.compute(x).ee_position, q)
        assert kin.sphere_jacobians.shape == (len(model.spheres), 3, 7)
        np.testing.assert_allclose(kin.sphere_jacobians, fd_spheres, atol=1e-7)
        np.testing.assert_allclose(kin.ee_jacobian, fd_ee, atol=1e-7)


def test_dense_sphere_jacobians_match_finite_differences() -> None:
    dense = RobotModel(spheres=fr3_link_spheres(per_link=3))
    for q in _configs(dense, 5, seed=12):
        fd = _finite_difference(lambda x: dense.compute(x).sphere_positions, q)
        np.testing.assert_allclose(dense.compute(q).sphere_jacobians, fd, atol=1e-7)


def test_ee_jacobian_matches_pinocchio_frame_jacobian(model: RobotModel) -> None:
    fid = model.model.getFrameId("fr3_flange")
    data = model.model.createData()
    for q in _configs(model, 50, seed=13):
        pin.computeJointJacobians(model.model, data, q)
        pin.updateFramePlacements(model.model, data)
        J6 = pin.getFrameJacobian(model.model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(model.compute(q).ee_jacobian, J6[:3], atol=1e-12)


def test_compute_returns_independent_results(model: RobotModel) -> None:
    """Results must not alias internal buffers: a later compute() must not change an earlier one."""
    q1, q2 = _configs(model, 2, seed=14)
    k1 = model.compute(q1)
    saved = (k1.ee_position.copy(), k1.ee_jacobian.copy(), k1.sphere_positions.copy(), k1.sphere_jacobians.copy())
    model.compute(q2)
    for before, after in zip(saved, (k1.ee_position, k1.ee_jacobian, k1.sphere_positions, k1.sphere_jacobians)):
        np.testing.assert_array_equal(before, after)
    np.testing.assert_array_equal(k1.q, q1)


# -- collision spheres --------------------------------------------------------------------------
def test_default_spheres_sit_on_the_link_midpoints(model: RobotModel) -> None:
    """Six spheres (links 2..7), each halfway between its joint origin and the next one."""
    assert model.sphere_names == [f"fr3_link{i}" for i in range(2, 8)]
    np.testing.assert_array_equal(model.sphere_radii, [DEFAULT_LINK_RADII[n] for n in model.sphere_names])
    offsets = {s.link: np.array(s.offset) for s in model.spheres}
    # By hand from the DH rows (origin of frame i+1 in frame i is (a, -sin(alpha) d, cos(alpha) d)).
    expected = {
        "fr3_link2": [0.0, -0.158, 0.0],  # to joint 3: d3 = 0.316, alpha3 = +pi/2
        "fr3_link3": [0.04125, 0.0, 0.0],  # to joint 4: a4 = 0.0825
        "fr3_link4": [-0.04125, 0.192, 0.0],  # to joint 5: a5 = -0.0825, d5 = 0.384, alpha5 = -pi/2
        "fr3_link5": [0.0, 0.0, 0.0],  # joints 5 and 6 share their origin
        "fr3_link6": [0.044, 0.0, 0.0],  # to joint 7: a7 = 0.088
        "fr3_link7": [0.0, 0.0, 0.0535],  # to the flange: d = 0.107
    }
    for link, off in expected.items():
        np.testing.assert_allclose(offsets[link], off, atol=1e-12, err_msg=link)
    # And in the world: the midpoint of consecutive DH frame origins, at random configurations.
    for q in _configs(model, 20, seed=15):
        origins = [T[:3, 3] for T in dh.dh_forward(q)]  # frames 1..7, flange
        kin = model.compute(q)
        for j, link_index in enumerate(range(2, 8)):
            mid = 0.5 * (origins[link_index - 1] + origins[link_index])
            np.testing.assert_allclose(kin.sphere_positions[j], mid, atol=1e-9)


def test_three_spheres_per_link() -> None:
    specs = fr3_link_spheres(per_link=3)
    assert len(specs) == 18
    assert len({s.name for s in specs}) == 18
    link4 = [np.array(s.offset) for s in specs if s.link == "fr3_link4"]
    segment = np.array([-0.0825, 0.384, 0.0])
    for k, off in enumerate(link4):
        np.testing.assert_allclose(off, (k + 0.5) / 3 * segment, atol=1e-12)
    dense = RobotModel(spheres=specs)
    assert dense.compute(dense.q_mid).sphere_positions.shape == (18, 3)


def test_sphere_config_entries() -> None:
    specs = spheres_from_config([{"name": "tool", "link": "fr3_link7", "offset": [0, 0, 0.2], "radius": 0.05}])
    assert specs == [SphereSpec("tool", "fr3_link7", (0.0, 0.0, 0.2), 0.05)]
    m = RobotModel(spheres=specs)
    q = m.q_mid
    T7 = dh.dh_forward(q)[6]
    np.testing.assert_allclose(m.compute(q).sphere_positions[0], T7[:3, :3] @ [0, 0, 0.2] + T7[:3, 3], atol=1e-12)


@pytest.mark.parametrize(
    "build",
    [
        lambda: SphereSpec("s", "fr3_link3", (0.0, 0.0, 0.0), -0.1),
        lambda: SphereSpec("s", "fr3_link3", (0.0, 0.0, 0.0), math.nan),
        lambda: SphereSpec("s", "fr3_link3", (0.0, math.inf, 0.0), 0.1),
        lambda: SphereSpec("s", "fr3_link3", (0.0, 0.0), 0.1),
        lambda: fr3_link_spheres({"fr3_link9": 0.1}),
        lambda: fr3_link_spheres({"fr3_link0": 0.1}),
        lambda: fr3_link_spheres(per_link=0),
        lambda: RobotModel(spheres=[SphereSpec("s", "fr3_gripper", (0.0, 0.0, 0.0), 0.1)]),
        lambda: RobotModel(ee_frame="fr3_tool_tcp"),
        lambda: spheres_from_config([{"link": "fr3_link3", "radius": 0.1}]),
        lambda: spheres_from_config([{"link": "fr3_link3", "offset": [0, 0, 0], "radius": -1}]),
    ],
    ids=[
        "negative-radius",
        "nan-radius",
        "inf-offset",
        "short-offset",
        "unknown-link",
        "base-link",
        "per-link-0",
        "link-not-in-model",
        "unknown-ee-frame",
        "missing-offset",
        "config-negative-radius",
    ],
)
def test_invalid_sphere_specs_raise(build) -> None:
    with pytest.raises(ValueError):
        build()


# -- joint limits -------------------------------------------------------------------------------
def _samples(count: int, seed: int, spread: float = 0.0) -> np.ndarray:
    """Random q (count, 7) inside the limits, or up to ``spread`` of the range beyond them."""
    rng = np.random.default_rng(seed)
    span = limits.Q_MAX - limits.Q_MIN
    return rng.uniform(limits.Q_MIN - spread * span, limits.Q_MAX + spread * span, size=(count, 7))


def test_velocity_bounds_are_ordered_everywhere_and_contain_zero_inside(model: RobotModel) -> None:
    inside = np.vstack([_samples(2000, 20), limits.Q_MIN, limits.Q_MAX, model.q_mid])
    anywhere = _samples(2000, 21, spread=0.2)
    for q in np.vstack([inside, anywhere]):
        lo, hi = model.velocity_bounds(q)
        assert np.all(lo <= hi), q
    for q in inside:
        lo, hi = model.velocity_bounds(q)
        assert np.all(lo <= 0.0) and np.all(hi >= 0.0), q
        assert np.all(lo >= -model.v_max) and np.all(hi <= model.v_max), q
    # Beyond a limit the box points back inside.
    above = limits.Q_MAX + 0.05
    lo, hi = model.velocity_bounds(above)
    assert np.all(hi < 0.0) and np.all(lo <= hi)
    below = limits.Q_MIN - 0.05
    lo, hi = model.velocity_bounds(below)
    assert np.all(lo > 0.0) and np.all(lo <= hi)


@pytest.mark.parametrize("side", ["hi", "lo"])
@pytest.mark.parametrize("rate_limits", [True, False])
def test_integrating_the_extreme_bound_never_leaves_the_limits(side: str, rate_limits: bool) -> None:
    """q += hi dt (or lo dt), dt = 1 ms, for 5 s from random q: always inside [q_min, q_max].

    ``velocity_bounds`` broadcasts over a batch of configurations (rows), so 300 runs go at once.
    """
    q = _samples(300, 22 if side == "hi" else 23)
    dt = limits.CONTROL_PERIOD
    for _ in range(5000):
        lo, hi = limits.velocity_bounds(q, rate_limits=rate_limits)
        q = q + (hi if side == "hi" else lo) * dt
        assert np.all(q >= limits.Q_MIN) and np.all(q <= limits.Q_MAX)
    # It does get there: within a few mm of the limit it is pushed against (or of the point
    # where libfranka's braking curve reaches zero, which lies inside the limit for some joints).
    target = limits.Q_MAX if side == "hi" else limits.Q_MIN
    assert np.max(np.abs(q - target)) < 0.02


def test_integrating_the_bound_single_configuration(model: RobotModel) -> None:
    """The same property through RobotModel.velocity_bounds for one configuration."""
    q = np.array([2.6, 1.7, -2.8, -0.2, 2.7, 4.4, -2.9])
    for _ in range(5000):
        lo, hi = model.velocity_bounds(q)
        q = q + np.where(np.arange(7) % 2 == 0, hi, lo) * limits.CONTROL_PERIOD
        assert np.all(q >= model.q_min) and np.all(q <= model.q_max)


def test_position_dependent_limits_match_libfranka_by_hand() -> None:
    """libfranka rate_limiting.h (FR3), joint 1: upper = min(2.62, max(0, -0.30 + sqrt(12 (2.7501 - q)))),
    lower = max(-2.62, min(0, 0.30 - sqrt(12 (2.7501 + q))))."""
    cases = {
        # q1: (lower, upper), worked out by hand
        0.0: (-2.62, 2.62),  # sqrt(33.0) - 0.3 = 5.44 > 2.62 -> saturated both ways
        2.5: (-2.62, -0.30 + math.sqrt(12.0 * 0.2501)),  # sqrt(3.0012) - 0.3 = 1.43240...
        2.7: (-2.62, -0.30 + math.sqrt(12.0 * 0.0501)),  # sqrt(0.6012) - 0.3 = 0.47537...
        2.745: (-2.62, 0.0),  # sqrt(0.0612) = 0.247 < 0.30 -> clamped at 0
        2.76: (-2.62, 0.0),  # beyond the stop: sqrt(max(0, negative)) = 0
        -2.7: (0.30 - math.sqrt(12.0 * 0.0501), 2.62),
    }
    for q1, (lo_expected, hi_expected) in cases.items():
        q = np.zeros(7)
        q[0] = q1
        q[3] = -1.5  # keep the other joints mid-range
        q[5] = 2.0
        lo, hi = limits.position_dependent_velocity_limits(q)
        assert lo[0] == pytest.approx(lo_expected, abs=1e-12), q1
        assert hi[0] == pytest.approx(hi_expected, abs=1e-12), q1
    assert -0.30 + math.sqrt(12.0 * 0.2501) == pytest.approx(1.43240, abs=1e-5)
    # Other joints, one value each: joint 4 near its upper stop -0.1458, joint 6 near its lower 0.54092.
    q = np.array([0.0, 0.0, 0.0, -0.5, 0.0, 0.6, 0.0])
    lo, hi = limits.position_dependent_velocity_limits(q)
    assert hi[3] == pytest.approx(-0.30 + math.sqrt(8.0 * (-0.1458 + 0.5)))
    assert lo[5] == pytest.approx(0.35 - math.sqrt(11.0 * (0.6 - 0.54092)))
    assert hi[4] == pytest.approx(5.26) and lo[4] == pytest.approx(-5.26)


def test_velocity_bounds_combine_barrier_datasheet_and_rate_limits() -> None:
    q = np.array([2.70, 0.0, 0.0, -1.5, 0.0, 2.0, 0.0])
    lo, hi = limits.velocity_bounds(q, gamma_q=10.0)
    rl_lo, rl_hi = limits.position_dependent_velocity_limits(q)
    barrier_hi = 10.0 * (limits.Q_MAX - q)
    np.testing.assert_allclose(hi, np.minimum.reduce([limits.V_MAX, barrier_hi, rl_hi]))
    np.testing.assert_allclose(lo, np.maximum.reduce([-limits.V_MAX, 10.0 * (limits.Q_MIN - q), rl_lo]))
    assert hi[0] == pytest.approx(min(10.0 * (2.7437 - 2.70), -0.30 + math.sqrt(12.0 * 0.0501)))


# -- bad q --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "q, match",
    [
        (np.full(7, np.nan), "non-finite"),
        (np.r_[np.zeros(6), np.inf], "non-finite"),
        (np.zeros(6), "shape"),
        (np.zeros(8), "shape"),
        (np.zeros((1, 7)), "shape"),
        (np.zeros((7, 1)), "shape"),
    ],
)
def test_compute_rejects_bad_q(model: RobotModel, q: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        model.compute(q)


def test_velocity_bounds_rejects_wrong_shape(model: RobotModel) -> None:
    with pytest.raises(ValueError):
        model.velocity_bounds(np.zeros(6))


def test_velocity_bounds_rejects_nan_q(model: RobotModel) -> None:
    with pytest.raises(ValueError):
        model.velocity_bounds(np.r_[np.zeros(6), np.nan])


def test_a_huge_finite_q_is_not_rejected_and_warns_nothing(model: RobotModel) -> None:
    # Finiteness is tested entry by entry: nothing on the way overflows (q . q would, here).
    q = np.r_[np.zeros(6), 1e200]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.compute(q)
        model.velocity_bounds(q)
    with pytest.raises(ValueError, match="non-finite"):
        model.compute(np.r_[np.zeros(6), -np.inf])


def test_velocity_bounds_never_exceed_the_datasheet_speed_outside_the_limits(model: RobotModel) -> None:
    q = limits.Q_MAX.copy()
    q[5] += 0.6
    lo, hi = model.velocity_bounds(q)
    assert np.all(lo >= -model.v_max) and np.all(hi <= model.v_max)
