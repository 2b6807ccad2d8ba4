"""Obstacle motion models (Eq. 17 spring-damper and the simple ones)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.motion import SpringDamper, motion_from_config


def test_spring_damper_is_eq17_with_speed_cap():
    m = SpringDamper(np.array([1.0, 0.0, 0.0]), k=2.0, b=0.5, vmax=10.0)
    target = np.zeros(3)
    p, v = m.step(0.0, 0.01, target)
    np.testing.assert_allclose(v, 2.0 * (target - [1.0, 0, 0]) - 0.5 * np.zeros(3))
    np.testing.assert_allclose(p, [1.0, 0, 0] + v * 0.01)
    v_prev = v
    p2, v2 = m.step(0.01, 0.01, target)
    np.testing.assert_allclose(v2, 2.0 * (target - p) - 0.5 * v_prev)
    capped = SpringDamper(np.array([1.0, 0.0, 0.0]), k=4.0, b=0.1, vmax=0.15)
    for i in range(100):
        _, v = capped.step(i * 0.01, 0.01, target)
        assert np.linalg.norm(v) <= 0.15 + 1e-12


def test_spring_damper_needs_target():
    with pytest.raises(ValueError, match="end-effector"):
        SpringDamper(np.zeros(3), 1.0, 0.1, 1.0).step(0, 0.01, None)


def test_linear_static_waypoints():
    lin = motion_from_config({"type": "linear", "start": [0, 0, 1], "velocity": [0.1, 0, 0]})
    p, v = lin.step(2.0, 0.01)
    np.testing.assert_allclose(p, [0.2, 0, 1])
    np.testing.assert_allclose(v, [0.1, 0, 0])
    st = motion_from_config({"type": "static", "start": [1, 2, 3]})
    np.testing.assert_allclose(st.step(5.0, 0.01)[0], [1, 2, 3])
    wp = motion_from_config({"type": "waypoints", "points": [[0, 0, 0, 0], [2, 2, 0, 0], [3, 2, 1, 0]]})
    p, v = wp.step(1.0, 0.01)
    np.testing.assert_allclose(p, [1, 0, 0])
    np.testing.assert_allclose(v, [1, 0, 0])
    p, v = wp.step(2.5, 0.01)
    np.testing.assert_allclose(p, [2, 0.5, 0])
    np.testing.assert_allclose(v, [0, 1, 0])
    np.testing.assert_allclose(wp.step(10.0, 0.01)[0], [2, 1, 0])


@pytest.mark.parametrize(
    "cfg, match",
    [
        ({"type": "linear", "start": [0, 0]}, "start"),
        ({"type": "linear", "start": [0, 0, 0]}, "velocity"),
        ({"type": "spring_damper", "start": [0, 0, 0], "k": 1, "b": 0, "vmax": 0}, "vmax"),
        ({"type": "waypoints", "points": [[1, 0, 0, 0], [0, 1, 1, 1]]}, "increasing"),
        ({"type": "nope"}, "type"),
        ("linear", "mapping"),
    ],
)
def test_bad_motion_config(cfg, match):
    with pytest.raises(ValueError, match=match):
        motion_from_config(cfg)
