"""Unit tests of the distance barriers (paper Eq. 11-13) and of ``SphereObstacles`` validation.

``barrier_rows`` turns every (obstacle i, robot sphere j) pair into one linear row
``C qdot >= lower`` with ``C = A_ij J_j`` and ``lower = -gamma_i h_ij + A_ij pdot_i``; so
``C qdot - (lower + gamma h) = A_ij (J_j qdot - pdot_i)`` is the time derivative of ``h_ij``
(Eq. 13), which is checked here against a central finite difference on the FR3 model.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.safety.barrier import MAX_LEVEL, FilterInputError, SphereObstacles, barrier_rows
from shared.robot.model import RobotModel

SETTINGS = dict(deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def fr3() -> RobotModel:
    return RobotModel()


def _obs(pos, vel=None, radii=None, prio=None, names=None) -> SphereObstacles:
    pos = np.atleast_2d(np.asarray(pos, dtype=float))
    k = pos.shape[0]
    vel = np.zeros((k, 3)) if vel is None else vel
    radii = np.full(k, 0.1) if radii is None else radii
    prio = np.zeros(k, dtype=int) if prio is None else prio
    return SphereObstacles(pos, vel, radii, prio, names or [])


def _point_robot(points, radii):
    """Spheres at ``points`` each moving with identity Jacobian on its own 3 joints (n = 3 m)."""
    P = np.atleast_2d(np.asarray(points, dtype=float))
    m = P.shape[0]
    J = np.zeros((m, 3, 3 * m))
    for j in range(m):
        J[j, :, 3 * j : 3 * j + 3] = np.eye(3)
    return P, J, np.asarray(radii, dtype=float)


# ---------------------------------------------------------------------------------------------
# Eq. 11: h, distance, normal on hand-computed cases
# ---------------------------------------------------------------------------------------------


def test_h_is_centre_distance_minus_radii_minus_eps_hand_computed():
    # Sphere at the origin (R_j = 0.1), obstacle at (0.3, 0.4, 0) (R_i = 0.05): distance 0.5.
    P, J, R = _point_robot([[0.0, 0.0, 0.0]], [0.1])
    obs = _obs([[0.3, 0.4, 0.0]], radii=np.array([0.05]))
    rows = barrier_rows(P, J, R, obs, np.array([1.0]), epsilon=0.01)
    assert rows.distance.shape == (1, 1)
    assert rows.distance[0, 0] == pytest.approx(0.5, abs=1e-15)
    assert rows.h[0, 0] == pytest.approx(0.5 - 0.1 - 0.05 - 0.01, abs=1e-15)
    # Normal: unit vector from the obstacle to the sphere, (p_j - p_i) / ||.||.
    np.testing.assert_allclose(rows.normal[0, 0], [-0.6, -0.8, 0.0], atol=1e-15)
    # Identity Jacobian: the row is the normal itself.
    np.testing.assert_allclose(rows.C, [[-0.6, -0.8, 0.0]], atol=1e-15)
    # Static obstacle: lower = -gamma h.
    np.testing.assert_allclose(rows.lower, [-1.0 * 0.34], atol=1e-15)


def test_h_negative_when_spheres_overlap_and_eps_zero_default():
    P, J, R = _point_robot([[1.0, 2.0, 3.0]], [0.2])
    obs = _obs([[1.0, 2.0, 3.25]], radii=np.array([0.1]))
    rows = barrier_rows(P, J, R, obs, np.array([2.0]))
    assert rows.h[0, 0] == pytest.approx(0.25 - 0.3)
    np.testing.assert_allclose(rows.normal[0, 0], [0.0, 0.0, -1.0], atol=1e-15)
    assert rows.lower[0] == pytest.approx(-2.0 * (0.25 - 0.3))


def test_lower_includes_obstacle_velocity_and_per_obstacle_gamma():
    # Sphere at origin, obstacle on +x moving toward it at 1 m/s: A = (-1,0,0), A pdot = +1.
    P, J, R = _point_robot([[0.0, 0.0, 0.0]], [0.05])
    obs = _obs(
        [[0.2, 0.0, 0.0], [0.0, -0.3, 0.0]],
        vel=np.array([[-1.0, 0.0, 0.0], [0.0, 0.5, 0.7]]),
        radii=np.array([0.05, 0.05]),
        prio=np.array([0, 1]),
    )
    gamma = np.array([1.0, 3.0])
    rows = barrier_rows(P, J, R, obs, gamma)
    h0, h1 = 0.2 - 0.1, 0.3 - 0.1
    np.testing.assert_allclose(rows.h[:, 0], [h0, h1], atol=1e-15)
    # obstacle 0: -1*h0 + (-1,0,0).(-1,0,0) ; obstacle 1: -3*h1 + (0,1,0).(0,0.5,0.7)
    np.testing.assert_allclose(rows.lower, [-h0 + 1.0, -3.0 * h1 + 0.5], atol=1e-14)
    np.testing.assert_allclose(rows.C, [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], atol=1e-15)


def test_rows_are_obstacle_major_with_obstacle_of_row():
    rng = np.random.default_rng(3)
    m, k = 4, 3
    P, J, R = _point_robot(rng.normal(size=(m, 3)), rng.uniform(0.02, 0.1, m))
    obs = _obs(rng.normal(size=(k, 3)), vel=rng.normal(size=(k, 3)), radii=rng.uniform(0.02, 0.1, k))
    gamma = rng.uniform(0.5, 2.0, k)
    rows = barrier_rows(P, J, R, obs, gamma, epsilon=0.02)
    assert rows.C.shape == (k * m, 3 * m)
    assert rows.lower.shape == (k * m,)
    assert rows.h.shape == rows.distance.shape == (k, m)
    assert rows.normal.shape == (k, m, 3)
    np.testing.assert_array_equal(rows.obstacle_of_row, np.repeat(np.arange(k), m))
    for i in range(k):
        for j in range(m):
            d = P[j] - obs.positions[i]
            dist = np.linalg.norm(d)
            a = d / dist
            r = i * m + j
            assert rows.distance[i, j] == pytest.approx(dist, rel=1e-12)
            assert rows.h[i, j] == pytest.approx(dist - R[j] - obs.radii[i] - 0.02, rel=1e-12, abs=1e-14)
            np.testing.assert_allclose(rows.normal[i, j], a, atol=1e-14)
            np.testing.assert_allclose(rows.C[r], a @ J[j], atol=1e-14)
            assert rows.lower[r] == pytest.approx(-gamma[i] * rows.h[i, j] + a @ obs.velocities[i], abs=1e-13)


def test_no_obstacles_gives_no_rows(fr3):
    kin = fr3.compute(fr3.q_mid)
    rows = barrier_rows(kin.sphere_positions, kin.sphere_jacobians, kin.sphere_radii, SphereObstacles.empty(), np.zeros(0))
    assert rows.C.shape == (0, fr3.n)
    assert rows.lower.shape == (0,)
    assert rows.h.shape == (0, len(kin.sphere_radii))


@pytest.mark.parametrize("offset", [0.0, 1e-12, 1e-10])
def test_coincident_centres_give_a_finite_row(offset):
    P, J, R = _point_robot([[0.1, 0.2, 0.3]], [0.05])
    obs = _obs([[0.1 + offset, 0.2, 0.3]], vel=np.array([[0.3, -0.2, 0.1]]), radii=np.array([0.04]))
    rows = barrier_rows(P, J, R, obs, np.array([1.0]), epsilon=0.01)
    for arr in (rows.C, rows.lower, rows.h, rows.distance, rows.normal):
        assert np.all(np.isfinite(arr))
    assert np.linalg.norm(rows.normal[0, 0]) == pytest.approx(1.0)
    assert rows.h[0, 0] == pytest.approx(offset - 0.05 - 0.04 - 0.01)


# ---------------------------------------------------------------------------------------------
# Eq. 13: dh/dt = A (J qdot - pdot), numerically on the FR3
# ---------------------------------------------------------------------------------------------


@settings(max_examples=80, **SETTINGS)
@given(
    qfrac=st.lists(st.floats(0.05, 0.95), min_size=7, max_size=7),
    qdot=st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7),
    obs_offset=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    pdot=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    sphere=st.integers(0, 5),
    gamma=st.floats(0.1, 5.0),
)
def test_dh_dt_matches_row_derivative(fr3, qfrac, qdot, obs_offset, pdot, sphere, gamma):
    q = fr3.q_min + np.array(qfrac) * (fr3.q_max - fr3.q_min)
    qdot = np.array(qdot)
    pdot = np.array(pdot)
    kin = fr3.compute(q)
    p0 = kin.sphere_positions[sphere] + np.array(obs_offset)
    p0 = p0 + np.array([0.0, 0.0, 0.03])  # keep clear of an exactly coincident centre
    radii = np.array([0.07])

    def h_at(qq, pp):
        kk = fr3.compute(qq)
        rr = barrier_rows(kk.sphere_positions, kk.sphere_jacobians, kk.sphere_radii, _obs([pp], radii=radii), np.array([gamma]), 0.01)
        return rr.h[0]

    kin_min = np.min(np.linalg.norm(kin.sphere_positions - p0, axis=1))
    if kin_min < 1e-3:  # normal ill-defined; covered by the coincident-centre test
        return
    obs = _obs([p0], vel=pdot[None, :], radii=radii)
    rows = barrier_rows(kin.sphere_positions, kin.sphere_jacobians, kin.sphere_radii, obs, np.array([gamma]), 0.01)
    analytic = rows.C @ qdot - (rows.lower + gamma * rows.h[0])  # = A (J qdot) - A pdot
    # Same, directly from the definition of Eq. 13
    direct = np.einsum("ma,man,n->m", rows.normal[0], kin.sphere_jacobians, qdot) - rows.normal[0] @ pdot
    np.testing.assert_allclose(analytic, direct, atol=1e-12)
    dt = 1e-6
    numeric = (h_at(q + qdot * dt, p0 + pdot * dt) - h_at(q - qdot * dt, p0 - pdot * dt)) / (2 * dt)
    np.testing.assert_allclose(analytic, numeric, atol=2e-6, rtol=1e-5)


def test_dh_dt_point_robot_exact():
    """With an identity Jacobian dh/dt = A (qdot - pdot) exactly for a straight-line motion."""
    P, J, R = _point_robot([[0.0, 0.0, 0.0]], [0.05])
    pdot = np.array([-0.3, 0.1, 0.2])
    obs = _obs([[0.4, 0.1, -0.2]], vel=pdot[None, :])
    rows = barrier_rows(P, J, R, obs, np.array([1.5]))
    qdot = np.array([0.2, -0.4, 0.1])
    analytic = (rows.C @ qdot - (rows.lower + 1.5 * rows.h[0]))[0]
    dt = 1e-6

    def h(s):
        d = P[0] + qdot * s - (obs.positions[0] + pdot * s)
        return np.linalg.norm(d) - 0.05 - 0.1

    assert analytic == pytest.approx((h(dt) - h(-dt)) / (2 * dt), abs=1e-8)


# ---------------------------------------------------------------------------------------------
# SphereObstacles validation: FilterInputError naming the bad field
# ---------------------------------------------------------------------------------------------

GOOD = dict(
    positions=np.array([[0.5, 0.0, 0.5], [0.4, 0.2, 0.6]]),
    velocities=np.zeros((2, 3)),
    radii=np.array([0.1, 0.05]),
    priorities=np.array([0, 1]),
)


def _with(**changes):
    kw = {k: np.array(v, copy=True) for k, v in GOOD.items()}
    kw.update(changes)
    return kw


def _bad(arr, index, value):
    arr = np.array(arr, dtype=float, copy=True)
    arr[index] = value
    return arr


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(positions=_bad(GOOD["positions"], (1, 2), np.nan)), "obstacles.positions"),
        (dict(positions=_bad(GOOD["positions"], (0, 0), np.inf)), "obstacles.positions"),
        (dict(positions=_bad(GOOD["positions"], (0, 1), -np.inf)), "obstacles.positions"),
        (dict(velocities=_bad(GOOD["velocities"], (0, 1), np.nan)), "obstacles.velocities"),
        (dict(velocities=_bad(GOOD["velocities"], (1, 0), np.inf)), "obstacles.velocities"),
        (dict(radii=_bad(GOOD["radii"], 0, np.nan)), "obstacles.radii"),
        (dict(radii=_bad(GOOD["radii"], 1, np.inf)), "obstacles.radii"),
        (dict(radii=np.array([0.1, -0.01])), "obstacles.radii"),
        (dict(positions=np.zeros((2, 2))), "obstacles.positions"),
        (dict(positions=np.zeros(3)), "obstacles.positions"),
        (dict(positions=np.zeros((2, 3, 1))), "obstacles.positions"),
        (dict(velocities=np.zeros((1, 3))), "obstacles.velocities"),
        (dict(velocities=np.zeros((2, 2))), "obstacles.velocities"),
        (dict(radii=np.array([0.1])), "obstacles.radii"),
        (dict(radii=np.array([[0.1], [0.1]])), "obstacles.radii"),
        (dict(priorities=np.array([0])), "obstacles.priorities"),
        (dict(priorities=np.array([0, 0.5])), "obstacles.priorities"),
        (dict(priorities=np.array([-1, 0])), "obstacles.priorities"),
        (dict(priorities=np.array([0, MAX_LEVEL + 1])), "obstacles.priorities"),
        (dict(priorities=np.array([0.0, np.nan])), "obstacles.priorities"),
        (dict(priorities=np.array([0.0, np.inf])), "obstacles.priorities"),
        (dict(positions="not numbers"), "obstacles.positions"),
        (dict(velocities=[[0, 0, 0], [0, 0]]), "obstacles.velocities"),
    ],
)
def test_obstacle_validation_names_field(changes, field):
    with pytest.raises(FilterInputError) as info:
        SphereObstacles(**_with(**changes))
    assert info.value.field.startswith(field), info.value.field
    assert isinstance(info.value, ValueError)
    assert str(info.value).startswith(info.value.field)


def test_negative_radius_field_names_the_index():
    with pytest.raises(FilterInputError) as info:
        SphereObstacles(**_with(radii=np.array([0.1, -0.01])))
    assert info.value.field == "obstacles.radii[1]"


def test_from_body_parts_is_the_decoded_message_unchanged_and_checks_only_what_is_derived():
    from shared.wire import decode, encode
    from shared.wire.vectors import example_messages

    msg = decode(encode(example_messages()["body_parts"]))
    obs = SphereObstacles.from_body_parts(msg)
    ref = SphereObstacles(msg.positions, msg.velocities, msg.radii, msg.priorities, list(msg.names))
    for f in ("positions", "velocities", "radii", "priorities"):
        a, b = getattr(obs, f), getattr(ref, f)
        assert a.dtype == b.dtype and np.array_equal(a, b), f
    assert obs.names == ref.names and len(obs) == msg.k
    inflated = SphereObstacles.from_body_parts(msg, msg.positions + 0.1, msg.radii + 0.05)
    assert np.allclose(inflated.radii, msg.radii + 0.05)
    # Derived arrays (the separation margin) are not the codec's: still refused if non-finite.
    with pytest.raises(FilterInputError) as info:
        SphereObstacles.from_body_parts(msg, _bad(msg.positions, (2, 1), np.inf))
    assert info.value.field == "obstacles.positions[2, 1]"
    with pytest.raises(FilterInputError) as info:
        SphereObstacles.from_body_parts(msg, radii=_bad(msg.radii, 3, -0.01))
    assert info.value.field == "obstacles.radii[3]"


def test_names_length_mismatch():
    with pytest.raises(FilterInputError) as info:
        SphereObstacles(**_with(), names=["head"])
    assert info.value.field == "obstacles.names"


def test_non_finite_field_index_is_plain_integers():
    with pytest.raises(FilterInputError) as info:
        SphereObstacles(**_with(positions=_bad(GOOD["positions"], (1, 2), np.nan)))
    assert info.value.field == "obstacles.positions[1, 2]"


def test_valid_obstacles_accepted_and_normalised():
    obs = SphereObstacles(**_with(priorities=np.array([0.0, 2.0])))
    assert len(obs) == 2
    assert obs.priorities.dtype.kind == "i"
    np.testing.assert_array_equal(obs.priorities, [0, 2])
    assert obs.names == ["obstacle0", "obstacle1"]
    # Zero radius and the highest level are valid.
    SphereObstacles(**_with(radii=np.array([0.0, 0.1]), priorities=np.array([MAX_LEVEL, 0])))


def test_empty_and_from_parts():
    e = SphereObstacles.empty()
    assert len(e) == 0 and e.positions.shape == (0, 3) and e.names == []
    assert len(SphereObstacles.from_parts([])) == 0
    obs = SphereObstacles.from_parts(
        [
            {"position": (0.5, 0.0, 0.5), "radius": 0.1, "priority": 0, "name": "head"},
            {"position": (0.4, 0.1, 0.3), "velocity": (0.1, 0.0, 0.0), "radius": 0.05, "priority": 1},
        ]
    )
    assert obs.names == ["head", "obstacle1"]
    np.testing.assert_array_equal(obs.velocities, [[0, 0, 0], [0.1, 0, 0]])
    np.testing.assert_array_equal(obs.priorities, [0, 1])
    with pytest.raises(FilterInputError) as info:
        SphereObstacles.from_parts([{"position": (0.5, 0.0, np.nan), "radius": 0.1}])
    assert info.value.field.startswith("obstacles.positions")
    with pytest.raises(FilterInputError) as info:
        SphereObstacles.from_parts([{"position": (0.5, 0.0, 0.5), "radius": -0.1}])
    assert info.value.field.startswith("obstacles.radii")
