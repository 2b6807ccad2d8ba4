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
    with pytest.raises(ValueError, match="non-finite"):
        fast.velocity_bounds(np.full(7, np.nan))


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
