"""Task trajectories (Table 1): analytic velocity, geometry, periodicity, config validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.controller import trajectories as tr
from services.controller.ik import PerformanceController
from services.controller.trajectories import (
    TRAJECTORIES,
    CircleXY,
    CircleYZ,
    Hold,
    PickPlace,
    Square,
    trajectory_from_config,
)
from shared.robot.model import RobotModel

CONFIGS: dict[str, dict] = {
    "hold": {"type": "hold", "position": [0.4, 0.1, 0.5]},
    "circle_xy": {"type": "circle_xy", "center": [0.45, 0.0, 0.45], "radius": 0.1, "period": 8.0},
    "circle_yz": {"type": "circle_yz", "center": [0.5, 0.05, 0.4], "radius": 0.12, "period": 6.0},
    "square": {"type": "square", "center": [0.45, 0.0, 0.45], "size": 0.2, "period": 8.0},
    "square_yz": {"type": "square", "center": [0.45, 0.0, 0.45], "size": 0.15, "period": 5.0, "plane": "yz"},
    "square_xz": {"type": "square", "center": [0.45, 0.0, 0.45], "size": 0.15, "period": 5.0, "plane": "xz"},
    "pick_place": {
        "type": "pick_place",
        "pick": [0.5, -0.2, 0.25],
        "place": [0.4, 0.25, 0.3],
        "lift": 0.15,
        "period": 10.0,
        "dwell": 0.2,
    },
    "pick_place_no_dwell": {
        "type": "pick_place",
        "pick": [0.5, -0.2, 0.25],
        "place": [0.4, 0.25, 0.3],
        "lift": 0.1,
        "period": 6.0,
        "dwell": 0.0,
    },
}


def _square_corner_times(traj: Square) -> np.ndarray:
    return np.arange(0, 4) * traj.period / 4.0


def _times(period: float, count: int = 400, periods: float = 2.5) -> np.ndarray:
    horizon = periods * (period if math.isfinite(period) else 10.0)
    rng = np.random.default_rng(0)
    return np.sort(rng.uniform(0.0, horizon, count))


# -- velocity is the derivative of position ----------------------------------------------------
@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_velocity_is_the_derivative_of_position(name: str) -> None:
    traj = trajectory_from_config(CONFIGS[name])
    h = 1e-6
    checked = 0
    for t in _times(traj.period):
        if isinstance(traj, Square):
            # The velocity jumps at the corners; keep the stencil off them.
            phase = t % traj.period
            corners = np.append(_square_corner_times(traj), traj.period)
            if np.min(np.abs(phase - corners)) < 10 * h:
                continue
        p_plus, _ = traj.sample(t + h)
        p_minus, _ = traj.sample(t - h)
        _, v = traj.sample(t)
        fd = (p_plus - p_minus) / (2 * h)
        # Central differences: truncation ~h^2 |p'''| (< 1e-11 here) plus rounding
        # ~eps |p| / h (~1e-10); 1e-7 m/s leaves a wide margin.
        np.testing.assert_allclose(v, fd, atol=1e-7, err_msg=f"{name} at t={t}")
        checked += 1
    assert checked > 300


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_samples_are_periodic_shaped_and_finite(name: str) -> None:
    traj = trajectory_from_config(CONFIGS[name])
    period = traj.period if math.isfinite(traj.period) else 7.3
    for t in (0.0, 0.1, 1.7, 3.14159, 5.0):
        p, v = traj.sample(t)
        assert p.shape == (3,) and v.shape == (3,)
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(v))
        for k in (1, 2, 7):
            p_k, v_k = traj.sample(t + k * period)
            np.testing.assert_allclose(p_k, p, atol=1e-9)
            np.testing.assert_allclose(v_k, v, atol=1e-9)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_sample_returns_fresh_arrays(name: str) -> None:
    traj = trajectory_from_config(CONFIGS[name])
    p, v = traj.sample(1.0)
    p += 100.0
    v += 100.0
    p2, v2 = traj.sample(1.0)
    assert np.all(np.abs(p2) < 10) and np.all(np.abs(v2) < 10)


@pytest.mark.parametrize("bad_t", [math.nan, math.inf, -math.inf])
def test_non_finite_time_raises(bad_t: float) -> None:
    for cfg in CONFIGS.values():
        with pytest.raises(ValueError, match="t must be finite"):
            trajectory_from_config(cfg).sample(bad_t)


# -- geometry -----------------------------------------------------------------------------------
def test_hold_stays_put() -> None:
    traj = Hold.from_config(CONFIGS["hold"])
    for t in _times(10.0, 50):
        p, v = traj.sample(t)
        np.testing.assert_array_equal(p, [0.4, 0.1, 0.5])
        np.testing.assert_array_equal(v, np.zeros(3))


@pytest.mark.parametrize("cls, plane_axes, normal", [(CircleXY, (0, 1), 2), (CircleYZ, (1, 2), 0)])
def test_circle_radius_centre_plane_and_speed(cls: type, plane_axes: tuple[int, int], normal: int) -> None:
    center, radius, period = np.array([0.5, -0.05, 0.4]), 0.12, 6.0
    traj = cls(center=tuple(center), radius=radius, period=period)
    ts = np.linspace(0.0, period, 241)
    ps = np.array([traj.sample(t)[0] for t in ts])
    vs = np.array([traj.sample(t)[1] for t in ts])
    np.testing.assert_allclose(np.linalg.norm(ps - center, axis=1), radius, atol=1e-12)
    np.testing.assert_allclose(ps[:, normal], center[normal], atol=1e-15)  # stays in its plane
    np.testing.assert_allclose(vs[:, normal], 0.0, atol=1e-15)
    np.testing.assert_allclose(ps[:-1].mean(axis=0), center, atol=1e-12)  # uniform samples of a turn
    np.testing.assert_allclose(np.linalg.norm(vs, axis=1), 2 * math.pi * radius / period, rtol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", ps - center, vs), 0.0, atol=1e-15)  # tangent
    # Starts on the first in-plane axis and turns towards the second.
    u, v = plane_axes
    p0, v0 = traj.sample(0.0)
    assert p0[u] == pytest.approx(center[u] + radius) and v0[v] > 0


def test_circle_defaults_are_the_documented_workspace() -> None:
    for cls in (CircleXY, CircleYZ):
        traj = cls.from_config({"type": cls.type_name})
        assert traj.center == (0.45, 0.0, 0.45)
        assert traj.radius == 0.1 and traj.period == 8.0


@pytest.mark.parametrize("plane", ["xy", "yz", "xz"])
def test_square_perimeter_at_constant_speed(plane: str) -> None:
    center, size, period = np.array([0.45, 0.02, 0.4]), 0.2, 8.0
    traj = Square(center=tuple(center), size=size, period=period, plane=plane)
    normal = ({0, 1, 2} - set(tr.PLANES[plane])).pop()
    corners = traj.corners()
    # Corners: the four vertices of a size x size square about the centre, in the plane.
    np.testing.assert_allclose(corners.mean(axis=0), center, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(np.diff(np.vstack([corners, corners[:1]]), axis=0), axis=1), size)
    np.testing.assert_allclose(corners[:, normal], center[normal])
    for k, t in enumerate(_square_corner_times(traj)):
        np.testing.assert_allclose(traj.sample(t)[0], corners[k], atol=1e-15)
    for t in _times(period, 200):
        p, v = traj.sample(t)
        assert np.linalg.norm(v) == pytest.approx(4 * size / period, rel=1e-12)
        assert np.count_nonzero(v) == 1  # axis-aligned legs
        offset = np.abs(np.delete(p - center, normal))
        assert np.max(offset) == pytest.approx(size / 2, abs=1e-12)  # on the perimeter
        assert p[normal] == pytest.approx(center[normal])


def test_square_velocity_is_piecewise_constant_with_jumps_only_at_corners() -> None:
    traj = Square()
    leg = traj.period / 4
    for k in range(4):
        vs = np.array([traj.sample(k * leg + f * leg)[1] for f in np.linspace(0.0, 0.999, 50)])
        np.testing.assert_allclose(vs, np.broadcast_to(vs[0], vs.shape), atol=1e-15)
        v_before = traj.sample(k * leg - 1e-9)[1]
        v_after = traj.sample(k * leg + 1e-9)[1]
        assert abs(float(v_before @ v_after)) < 1e-15  # 90 degree turn at the corner
        p_before = traj.sample(k * leg - 1e-9)[0]
        p_after = traj.sample(k * leg + 1e-9)[0]
        assert np.linalg.norm(p_after - p_before) < 1e-9  # position continuous (C0)


def test_pick_place_path_and_time_law() -> None:
    cfg = CONFIGS["pick_place"]
    traj = PickPlace.from_config(cfg)
    pick, place = np.array(cfg["pick"]), np.array(cfg["place"])
    z_top = max(pick[2], place[2]) + cfg["lift"]
    period, dwell = cfg["period"], cfg["dwell"]
    rest = 0.5 * dwell * period
    # Dwell at pick [0, rest), at place half a period later.
    for t in np.linspace(0.0, rest, 10, endpoint=False):
        p, v = traj.sample(t)
        np.testing.assert_allclose(p, pick, atol=1e-15)
        np.testing.assert_array_equal(v, np.zeros(3))
    half = 0.5 * period
    for t in np.linspace(half, half + rest, 10, endpoint=False):
        p, v = traj.sample(t)
        np.testing.assert_allclose(p, place, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    # The path never goes below the lower of pick/place or above the transfer height, the
    # horizontal move happens only at the transfer height, and motion is vertical otherwise.
    ts = np.linspace(0.0, period, 4001)
    samples = [traj.sample(t) for t in ts]
    ps = np.array([s[0] for s in samples])
    vs = np.array([s[1] for s in samples])
    assert ps[:, 2].min() >= min(pick[2], place[2]) - 1e-12
    assert ps[:, 2].max() == pytest.approx(z_top)
    horizontal = np.linalg.norm(vs[:, :2], axis=1) > 1e-9
    np.testing.assert_allclose(ps[horizontal, 2], z_top, atol=1e-12)
    moving_vertically = np.abs(vs[:, 2]) > 1e-9
    assert not np.any(horizontal & moving_vertically)  # stops at the corners (right angles)
    # Velocity is continuous (minimum-jerk legs): between samples it changes by at most
    # a_peak dt, with a_peak = (10 / sqrt 3) L / T_leg^2 the minimum-jerk peak acceleration.
    lengths = np.linalg.norm(np.diff(traj.waypoints(), axis=0), axis=1)
    t_legs = 0.5 * period * (1 - dwell) * lengths / lengths.sum()
    a_peak = float(np.max(10 / math.sqrt(3) * lengths / t_legs**2))
    dv = np.linalg.norm(np.diff(vs, axis=0), axis=1)
    assert dv.max() <= a_peak * (ts[1] - ts[0]) * (1 + 1e-6)
    np.testing.assert_allclose(vs[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(vs[-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(ps[-1], pick, atol=1e-12)  # closed loop: back at pick


def test_pick_place_waypoints_and_legs_share_peak_speed() -> None:
    traj = PickPlace(pick=(0.5, -0.2, 0.25), place=(0.4, 0.25, 0.3), lift=0.15, period=10.0, dwell=0.2)
    w = traj.waypoints()
    np.testing.assert_allclose(w[1], [0.5, -0.2, 0.45])
    np.testing.assert_allclose(w[2], [0.4, 0.25, 0.45])
    ts = np.linspace(0.0, 5.0, 20001)
    speed = np.array([np.linalg.norm(traj.sample(t)[1]) for t in ts])
    # Minimum jerk peaks at 1.875 L / T_leg; with T_leg proportional to L every leg peaks the same.
    lengths = np.linalg.norm(np.diff(w, axis=0), axis=1)
    t_leg = 0.5 * 10.0 * 0.8 * lengths / lengths.sum()
    expected_peak = 1.875 * lengths[0] / t_leg[0]
    assert speed.max() == pytest.approx(expected_peak, rel=1e-6)


def test_min_jerk_blend() -> None:
    s0, ds0 = tr._min_jerk(0.0)
    s1, ds1 = tr._min_jerk(1.0)
    sh, dsh = tr._min_jerk(0.5)
    assert (s0, ds0, s1, ds1) == (0.0, 0.0, 1.0, 0.0)
    assert sh == pytest.approx(0.5) and dsh == pytest.approx(1.875)


# -- registry and configuration -----------------------------------------------------------------
def test_registry_names_the_table1_tasks() -> None:
    assert set(TRAJECTORIES) == {"hold", "circle_xy", "circle_yz", "square", "pick_place"}
    for name, cls in TRAJECTORIES.items():
        traj = trajectory_from_config({"type": name})  # every field has a default
        assert isinstance(traj, cls) and traj.type_name == name


def test_trajectories_are_frozen() -> None:
    traj = CircleXY()
    with pytest.raises(AttributeError):
        traj.radius = 0.2  # type: ignore[misc]


def test_config_values_are_normalised() -> None:
    traj = trajectory_from_config({"type": "circle_xy", "center": np.array([1, 2, 3]), "radius": 1, "period": 2})
    assert traj.center == (1.0, 2.0, 3.0) and isinstance(traj.center[0], float)
    assert isinstance(traj.radius, float)


@pytest.mark.parametrize(
    "cfg, field",
    [
        ({}, "trajectory.type"),
        ({"type": "spiral"}, "trajectory.type"),
        ({"type": "circle_xy", "radius": 0.0}, "trajectory.radius must be > 0"),
        ({"type": "circle_xy", "radius": -0.1}, "trajectory.radius must be > 0"),
        ({"type": "circle_yz", "radius": "big"}, "trajectory.radius"),
        ({"type": "circle_yz", "period": 0}, "trajectory.period must be > 0"),
        ({"type": "circle_xy", "period": math.nan}, "trajectory.period"),
        ({"type": "circle_xy", "period": True}, "trajectory.period"),
        ({"type": "circle_xy", "center": [0.4, 0.0]}, "trajectory.center"),
        ({"type": "circle_xy", "center": [0.4, math.inf, 0.0]}, "trajectory.center"),
        ({"type": "circle_xy", "radiu": 0.1}, "unknown key 'trajectory.radiu'.*did you mean 'radius'"),
        ({"type": "hold", "position": "here"}, "trajectory.position"),
        ({"type": "hold", "radius": 0.1}, "unknown key 'trajectory.radius'"),
        ({"type": "square", "size": -1}, "trajectory.size must be > 0"),
        ({"type": "square", "plane": "xx"}, "trajectory.plane"),
        ({"type": "square", "plane": ["x", "y"]}, "trajectory.plane"),
        ({"type": "pick_place", "lift": 0.0}, "trajectory.lift must be > 0"),
        ({"type": "pick_place", "dwell": 1.0}, "trajectory.dwell"),
        ({"type": "pick_place", "dwell": -0.1}, "trajectory.dwell"),
        ({"type": "pick_place", "pick": [0.4, 0.0, 0.3], "place": [0.4, 0.0, 0.5]}, "trajectory.place"),
        ({"type": "pick_place", "pick": [0.4, None, 0.3]}, "trajectory.pick"),
    ],
)
def test_bad_config_raises_naming_the_field(cfg: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        trajectory_from_config(cfg)


def test_class_factory_rejects_a_config_of_another_type() -> None:
    with pytest.raises(ValueError, match="trajectory.type"):
        CircleXY.from_config({"type": "circle_yz"})
    with pytest.raises(ValueError, match="mapping"):
        trajectory_from_config(["circle_xy"])  # type: ignore[arg-type]


def test_direct_construction_is_validated_too() -> None:
    with pytest.raises(ValueError, match="trajectory.radius"):
        CircleYZ(radius=-1.0)
    with pytest.raises(ValueError, match="trajectory.dwell"):
        PickPlace(dwell=2.0)


# -- the defaults are reachable and trackable by the performance controller -----------------------
@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_default_trajectories_are_tracked_inside_the_joint_limits(name: str) -> None:
    """Closed loop Eq. 5 on each default trajectory: small error, joints well inside the limits."""
    model = RobotModel()
    controller = PerformanceController(model)
    traj = trajectory_from_config({"type": name})
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
    # Settle on the start point first (converges in ~3 s at lambda = 2 from ~0.1 m away).
    p_start, _ = traj.sample(0.0)
    dt = 2e-3
    for _ in range(int(3.0 / dt)):
        q = q + dt * controller.qdot_perf(q, p_start, np.zeros(3))
    period = traj.period if math.isfinite(traj.period) else 2.0
    worst, margin = 0.0, np.inf
    for t in np.arange(0.0, period, dt):
        p_des, v_des = traj.sample(t)
        kin = model.compute(q)
        worst = max(worst, float(np.linalg.norm(kin.ee_position - p_des)))
        qdot = controller.qdot_perf(q, p_des, v_des, kin)
        assert np.all(np.abs(qdot) < 0.5 * model.v_max)
        q = q + dt * qdot
        margin = min(margin, float(np.min(np.minimum(q - model.q_min, model.q_max - q))))
    # With the paper's damping (0.01) the feed-forward and the posture term leak into the task
    # (ik.py docstring): at lambda = 2 that is a ~5 mm offset and up to ~14 mm at the square's
    # corners (measured), not the zero error of an exact pseudo-inverse.
    assert worst < 0.02, f"{name}: max tracking error {worst:.4f} m"
    assert margin > 0.1, f"{name}: came within {margin:.3f} rad of a joint limit"
