"""The compiled kernels give the NumPy reference's numbers (robot model, barrier rows)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.robot import kernels
from shared.robot.geometry import load_collision_model
from shared.robot.model import RobotModel

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled (HCBF_KERNELS=0 or no numba)")

TOOL = [{"type": "box", "name": "part", "center": [0, 0, 0.2], "half_extents": [0.03, 0.05, 0.04],
         "axes": [[1, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]]}]


def _pair(geometry):
    fast, ref = RobotModel(geometry=geometry), RobotModel(geometry=geometry)
    ref.use_kernels = False
    return fast, ref


@pytest.mark.parametrize("geometry", ["paper", "fr3_hand", load_collision_model("fr3_flange", TOOL)])
def test_kinematics_and_bounds_equal_the_reference(geometry) -> None:
    fast, ref = _pair(geometry)
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = fast.random_configuration(rng) * rng.uniform(0.9, 1.1)  # some outside the limits
        a, b = fast.compute(q), ref.compute(q)
        np.testing.assert_allclose(a.ee_position, b.ee_position, atol=1e-12)
        np.testing.assert_allclose(a.ee_jacobian, b.ee_jacobian, atol=1e-12)
        for f in ("a", "b", "Jc", "Jw", "axes"):
            np.testing.assert_allclose(getattr(a.geometry, f), getattr(b.geometry, f), atol=1e-12, err_msg=f)
        for ga, gb in zip(fast.velocity_bounds(q, 7.0), ref.velocity_bounds(q, 7.0)):
            np.testing.assert_allclose(ga, gb, atol=1e-12)
    # Any non-finite joint, on both paths; a strided q is taken as well (copied contiguous).
    for model in (fast, ref):
        for j in (0, 3, 6):
            for bad in (np.nan, np.inf, -np.inf):
                q = np.zeros(7)
                q[j] = bad
                with pytest.raises(ValueError, match="non-finite"):
                    model.velocity_bounds(q)
                with pytest.raises(ValueError, match="non-finite"):
                    model.compute(q)
        strided = np.zeros((7, 2))[:, 0]
        np.testing.assert_array_equal(model.compute(strided).ee_position, ref.compute(np.zeros(7)).ee_position)
    assert kernels.finite(np.zeros(0)) and not kernels.finite(np.array([0.0, np.nan]))


@pytest.mark.parametrize("geometry", ["paper", "fr3_hand", load_collision_model("fr3_flange", TOOL)])
def test_rows_equal_the_reference(geometry) -> None:
    from services.safety.barrier import SphereObstacles, geometry_rows

    model = RobotModel(geometry=geometry)
    rng = np.random.default_rng(1)
    for _ in range(40):
        g = model.compute(model.random_configuration(rng)).geometry
        k = int(rng.integers(0, 6))
        j = rng.integers(0, len(g), size=k)
        # near, on and inside primitives (boxes included), some exactly at a reference point
        P = g.a[j] + rng.normal(0, 0.1, (k, 3)) * rng.integers(0, 2, (k, 1))
        obs = SphereObstacles(P, rng.normal(0, 0.3, (k, 3)), rng.uniform(0, 0.1, k), rng.integers(0, 3, k))
        gamma = rng.uniform(0.5, 2, k)
        fast, ref = geometry_rows(g, obs, gamma, 0.02), geometry_rows(g, obs, gamma, 0.02, reference=True)
        for f in ("C", "lower", "h", "distance", "normal", "actuated", "obstacle_of_row"):
            np.testing.assert_allclose(getattr(fast, f), getattr(ref, f), atol=1e-12, err_msg=f)


@pytest.mark.parametrize("field, index, value", [
    ("a", (1, 2), np.nan), ("b", (0, 0), np.inf), ("Jc", (2, 1, 3), -np.inf), ("Jw", (3, 0, 6), np.nan),
    ("radius", (4,), -0.01), ("radius", (0,), np.nan),
])
def test_compiled_input_check_rejects_what_the_reference_rejects(field, index, value) -> None:
    from services.safety.barrier import FilterInputError, SphereObstacles
    from services.safety.filter import HierarchicalCBFFilter

    model = RobotModel(geometry="fr3_hand")  # capsules: Jw is checked too
    q = model.q_mid
    g = model.compute(q).geometry
    setattr(g, field, getattr(g, field).copy())
    getattr(g, field)[index] = value
    lo, hi = model.velocity_bounds(q)
    obs = SphereObstacles(np.array([[0.5, 0.0, 0.5]]), np.zeros((1, 3)), np.array([0.1]), np.array([0]))
    for use_kernels in (True, False):
        filt = HierarchicalCBFFilter(7)
        filt.use_kernels = use_kernels
        with pytest.raises(FilterInputError) as info:
            filt.solve_geometry(np.zeros(7), g, obs, lo, hi)
        assert info.value.field.startswith(f"geometry.{field}"), info.value.field
    for bad in ("qdot_perf", "qdot_lo"):
        args = dict(qdot_perf=np.zeros(7), qdot_lo=lo.copy(), qdot_hi=hi)
        args[bad][3] = np.nan
        filt = HierarchicalCBFFilter(7)
        with pytest.raises(FilterInputError) as info:
            filt.solve_geometry(args["qdot_perf"], model.compute(q).geometry, obs, args["qdot_lo"], args["qdot_hi"])
        assert info.value.field.startswith(bad)


def test_chain_kernel_gives_pinocchios_joint_poses_and_jacobian_for_any_revolute_axis() -> None:
    import pinocchio as pin

    model = pin.Model()
    rng = np.random.default_rng(4)
    joints = [pin.JointModelRX(), pin.JointModelRY(), pin.JointModelRZ(), pin.JointModelRevoluteUnaligned(0.0, 0.6, 0.8)]
    parent = 0
    for k, joint in enumerate(joints * 2):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
        parent = model.addJoint(parent if k % 3 else 0, joint, placement, f"j{k}")  # a tree, not only a chain
    data = model.createData()
    rm = RobotModel.__new__(RobotModel)
    rm.model, rm._joint_ids = model, list(range(model.njoints))
    chain = RobotModel._revolute_chain(rm)
    assert chain is not None
    for _ in range(20):
        q = rng.uniform(-3, 3, model.nq)
        pin.computeJointJacobians(model, data, q)  # and the forward kinematics
        H, J = kernels.chain(q, *chain)
        for j in range(model.njoints):
            np.testing.assert_allclose(H[j], data.oMi[j].homogeneous, atol=1e-12)
        np.testing.assert_allclose(J, data.J, atol=1e-12)


@pytest.mark.parametrize("geometry", ["paper", "fr3_hand"])
def test_braking_kernel_equals_the_reference_reduction(geometry) -> None:
    """The acceleration-aware rows (default: level 0) are the same with and without the kernel,
    at rest and moving, with approaches slower and faster than a row's escape speed."""
    from services.safety.barrier import SphereObstacles
    from services.safety.filter import FilterConfig, HierarchicalCBFFilter

    model = RobotModel(geometry=geometry)
    cfg = FilterConfig(acceleration_aware={0: True, 2: True})
    fast, ref = HierarchicalCBFFilter(7, cfg), HierarchicalCBFFilter(7, cfg)
    ref.use_kernels = False
    rng = np.random.default_rng(2)
    moved = 0
    for _ in range(60):
        g = model.compute(model.random_configuration(rng)).geometry
        k = int(rng.integers(1, 5))
        j = rng.integers(0, len(g), size=k)
        P = g.a[j] + rng.normal(0, 0.15, (k, 3))
        obs = SphereObstacles(P, rng.normal(0, 1.5, (k, 3)), rng.uniform(0.02, 0.1, k), rng.integers(0, 3, k))
        dq = None if rng.random() < 0.3 else rng.normal(0, 1.0, 7)
        a, la = fast.cycle_rows(g, obs, dq, model.a_max, 5000.0, model.v_max)
        b, lb = ref.cycle_rows(g, obs, dq, model.a_max, 5000.0, model.v_max)
        np.testing.assert_array_equal(la, lb)
        np.testing.assert_allclose(a.lower, b.lower, rtol=1e-12, atol=1e-12)
        plain, _ = HierarchicalCBFFilter(7, FilterConfig(acceleration_aware={})).cycle_rows(g, obs, dq)
        moved += int(np.any(a.lower > plain.lower + 1e-9))
    assert moved > 20  # the cases reduce rows, not only opening ones


def test_most_imminent_equals_the_reference():
    # Random rows, with ties (several obstacles already touching: time to contact 0, decided by
    # the smallest h) and obstacles moving away (no contact: infinite time).
    from services.safety import kernels as filter_kernels
    from services.safety.barrier import BarrierRows
    from services.safety.filter import HierarchicalCBFFilter

    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(300):
        k, m = int(rng.integers(1, 5)), int(rng.integers(1, 7))
        h = rng.normal(0.1, 0.1, (k, m))
        if rng.random() < 0.3:
            h[rng.random((k, m)) < 0.5] = -0.01 * rng.integers(1, 3)
        normal = rng.normal(size=(k, m, 3))
        normal /= np.linalg.norm(normal, axis=2, keepdims=True)
        velocities = rng.normal(size=(k, 3)) * (rng.random((k, 1)) < 0.8)
        rows = BarrierRows.__new__(BarrierRows)
        rows.h, rows.normal = h, normal
        obstacles = type("Obstacles", (), {"velocities": velocities})()
        candidates = np.flatnonzero(rng.random(k) < 0.7)
        if not candidates.size:
            continue
        ref = HierarchicalCBFFilter._most_imminent(rows, obstacles, candidates)
        assert filter_kernels.most_imminent(h, normal, velocities, candidates) == ref
        seen.add(ref)
    assert len(seen) == 4


def test_violations_equal_the_reference():
    # An answer's largest row violation and each level's relaxation (``_status`` / ``_result``):
    # random rows with unactuated ones (bound -inf), environment rows after the body rows (level
    # -1: in the largest violation, never in a level's relaxation), repeated levels in any order,
    # answers that keep every row (relaxations 0) and no rows at all.
    from services.safety.barrier import BarrierRows
    from services.safety.filter import HierarchicalCBFFilter

    fast, ref = HierarchicalCBFFilter(7), HierarchicalCBFFilter(7)
    ref.use_kernels = False
    rng = np.random.default_rng(5)
    relaxed = kept = 0
    for trial in range(400):
        k, m, env = int(rng.integers(0, 5)), int(rng.integers(0, 7)), int(rng.integers(0, 3))
        count = k * m + env
        C = rng.normal(size=(count, 7))
        lower = rng.normal(0.0, 0.5, count)
        lower[rng.random(count) < 0.1] = -np.inf
        levels = rng.integers(0, 4, k)
        level_of_row = np.concatenate([np.repeat(levels, m), np.full(env, -1)]).astype(np.int64)
        rows = BarrierRows(C, lower, np.zeros((k, m)), np.zeros((k, m)), np.zeros((k, m, 3)),
                           np.concatenate([np.repeat(np.arange(k), m), np.full(env, -1)]))
        qdot = rng.normal(size=7) * (trial % 5 != 0)
        if trial % 7 == 0:
            rows.lower = C @ qdot - 0.1  # every row holds
        got, want = fast._violations(rows, level_of_row, qdot), ref._violations(rows, level_of_row, qdot)
        assert got[0] == pytest.approx(want[0], rel=1e-12, abs=1e-12)
        assert list(got[1]) == list(want[1])  # the same levels, in the same order
        for lv, value in want[1].items():
            assert got[1][lv] == pytest.approx(value, rel=1e-12, abs=1e-12)
            relaxed += value > 0.0
            kept += value == 0.0
        assert fast._violations(rows, level_of_row, qdot) is got  # kept for the same answer
    assert relaxed > 100 and kept > 100


@pytest.mark.parametrize("geometry", ["paper", "fr3_hand", load_collision_model("fr3_flange", TOOL)])
def test_environment_planes_equal_the_reference(geometry) -> None:
    """The static planes' compiled rows give the NumPy reference's (row order, C, lower, h, the
    plane of each row, actuated), boxes' corners and capsules' ends included."""
    from services.safety.environment import Environment

    model = RobotModel(geometry=geometry)
    rng = np.random.default_rng(4)
    for trial in range(30):
        planes = [{"type": "plane", "name": f"p{i}", "normal": list(rng.normal(size=3)),
                   "point": list(rng.uniform(-0.5, 0.5, 3))} for i in range(int(rng.integers(1, 4)))]
        env = Environment.from_config(planes)
        g = model.compute(model.random_configuration(rng)).geometry
        a = env.rows(g, 1.7, 0.02)
        b = env.rows(g, 1.7, 0.02, reference=True)
        for f in ("C", "lower", "h"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-12, err_msg=f)
        np.testing.assert_array_equal(a.obstacle_of_row, b.obstacle_of_row)
        np.testing.assert_array_equal(a.actuated, b.actuated)
        # A plane replaced in the environment's list is seen (the normals are cached per plane).
        if trial == 0:
            env.planes[0] = Environment.from_config([{**planes[0], "point": [0, 0, 1.0]}]).planes[0]
            np.testing.assert_allclose(env.rows(g, 1.7, 0.02).h, env.rows(g, 1.7, 0.02, reference=True).h, atol=1e-12)


def test_min_per_owner_equals_the_reference() -> None:
    """The static obstacles' smallest h (filter._finish): the owners with rows, ascending, and
    their minima, as np.unique and a masked min give them."""
    from services.safety import kernels as safety_kernels

    rng = np.random.default_rng(2)
    for _ in range(200):
        r = int(rng.integers(1, 40))
        owner = np.sort(rng.integers(0, 5, size=r)) if rng.random() < 0.5 else rng.integers(0, 5, size=r)
        h = rng.normal(size=r)
        owners, lowest = safety_kernels.min_per_owner(h, owner.astype(np.int64))
        expected = {int(i): float(h[owner == i].min()) for i in np.unique(owner).tolist()}
        assert dict(zip(owners.tolist(), lowest.tolist())) == expected
        assert owners.tolist() == sorted(expected)


@pytest.mark.parametrize("geometry", ["paper", "fr3_hand", load_collision_model("fr3_flange", TOOL)])
def test_environment_boxes_equal_the_reference(geometry) -> None:
    """The static boxes' compiled rows give the NumPy reference's: h and lower to rounding, the
    rows' C to the witness search's accuracy (its final bracket, 0.618^40 of the segment: the
    witness to ~1e-8 m, C to ~1e-8; where the distance along a segment is nearly flat, any
    point of the flat part is a witness, ~3e-7 seen), the same rows, owners and actuation."""
    from services.safety.environment import Environment

    model = RobotModel(geometry=geometry)
    rng = np.random.default_rng(5)
    inside = 0
    for _ in range(60):
        g = model.compute(model.random_configuration(rng)).geometry
        boxes = [{"type": "box", "name": f"b{i}", "center": list(g.a[rng.integers(len(g))] + rng.normal(scale=0.15, size=3)),
                  "half_extents": list(rng.uniform(0.02, 0.2, 3)),
                  "axes": np.linalg.qr(rng.normal(size=(3, 3)))[0].tolist()} for i in range(int(rng.integers(1, 3)))]
        env = Environment.from_config([{"type": "plane", "name": "floor", "normal": [0, 0, 1]}, *boxes])
        a = env.rows(g, 1.3, 0.02)
        b = env.rows(g, 1.3, 0.02, reference=True)
        np.testing.assert_allclose(a.h, b.h, atol=1e-12)
        np.testing.assert_allclose(a.lower, b.lower, atol=1e-12)
        np.testing.assert_allclose(a.C, b.C, atol=1e-6)
        np.testing.assert_array_equal(a.obstacle_of_row, b.obstacle_of_row)
        np.testing.assert_array_equal(a.actuated, b.actuated)
        inside += int((a.h[a.obstacle_of_row > 0] < -0.02).any())
    assert inside  # some primitives' cores inside a box (the signed distance's inner branch)
