"""Separation over the reaction time: the service's and the simulation's margin."""

from __future__ import annotations

import numpy as np
import pytest

from hcbf.sim import run_simulation
from services.safety.separation import SeparationConfig, separate, separate_checked
from services.scenario import ScenarioError, parse_scenario


def test_extrapolated_with_capped_velocity_and_inflated_by_vh_tr() -> None:
    cfg = SeparationConfig()
    speeds = cfg.speeds(["head", "left_hand", "torso", "right_wrist"])
    np.testing.assert_allclose(speeds, [1.6, 2.0, 1.6, 2.0])
    P = np.zeros((2, 3))
    V = np.array([[0.5, 0.0, 0.0], [0.0, 9.0, 0.0]])  # the second faster than v_h: capped
    pos, radii, margin = separate(P, V, np.array([0.1, 0.05]), np.array([0.1, 0.2]), np.array([1.6, 2.0]))
    np.testing.assert_allclose(pos, [[0.05, 0, 0], [0, 0.4, 0]])
    np.testing.assert_allclose(margin, [0.16, 0.4])
    np.testing.assert_allclose(radii, [0.26, 0.45])
    # no reaction time, no change (ideal perception: the paper's experiments)
    pos0, r0, m0 = separate(P, V, np.array([0.1, 0.05]), 0.0, np.array([1.6, 2.0]))
    np.testing.assert_array_equal(pos0, P)
    np.testing.assert_array_equal(m0, 0.0)


def test_part_speed_overrides_and_validation() -> None:
    cfg = SeparationConfig(part_speeds={"head": 1.0})
    assert cfg.speeds(["head"])[0] == 1.0
    with pytest.raises(ValueError, match="part_speeds"):
        SeparationConfig(part_speeds={"head": -1}).validate()


def _scenario(margin: str, latency: float) -> dict:
    return {
        "duration": 0.6, "dt": 0.01, "robot": {"geometry": "fr3_hand"},
        "trajectory": {"type": "hold", "position": [0.47, 0.0, 0.52]},
        "perception": {"rate_hz": 30, "latency_s": latency, "margin": margin},
        "obstacles": [{"name": "right_hand", "priority": 1, "radius": 0.05,
                       "motion": {"type": "linear", "start": [1.2, 0.0, 0.5], "velocity": [-0.5, 0, 0]}}],
    }


def test_sim_perception_chain_margins() -> None:
    """30 Hz + 50 ms: the reaction margin is v_h (age + dt) at every step; the old rule gave 0."""
    new = run_simulation(parse_scenario(_scenario("reaction", 0.05))).obstacles[0]
    old = run_simulation(parse_scenario(_scenario("legacy", 0.05))).obstacles[0]
    none = run_simulation(parse_scenario(_scenario("none", 0.05))).obstacles[0]
    lo, hi = 2.0 * (0.05 + 0.01), 2.0 * (0.05 + 1 / 30 + 0.01)
    assert lo - 1e-9 <= new["margin_max"] <= hi + 1e-9
    assert old["margin_max"] == 0.0 and none["margin_max"] == 0.0  # every frame younger than 0.1 s
    late = run_simulation(parse_scenario(_scenario("legacy", 0.1))).obstacles[0]
    assert late["margin_max"] > 0.2  # the old rule jumps once frames pass 0.1 s


def test_perception_keys_are_checked() -> None:
    raw = _scenario("reaction", 0.05)
    raw["perception"]["latncy_s"] = 0.1
    with pytest.raises(ScenarioError, match="latncy_s"):
        parse_scenario(raw)
    raw = _scenario("sometimes", 0.05)
    with pytest.raises(ScenarioError, match="perception.margin"):
        parse_scenario(raw)


def test_compiled_separation_is_the_reference_bit_for_bit() -> None:
    """``separate_checked`` (the service's path, ``kernels.separation``) gives :func:`separate`'s
    numbers exactly: capped and uncapped velocities, zero velocity, negative reaction times
    (clipped to 0), no parts; its flag says the outputs are finite with radii >= 0."""
    rng = np.random.default_rng(7)
    for k in (0, 1, 3, 18, 60):
        P = rng.normal(size=(k, 3))
        V = rng.normal(size=(k, 3)) * rng.choice([0.0, 0.5, 3.0], size=(k, 1))  # some at rest, some capped
        R = rng.uniform(0.0, 0.2, k)
        T = rng.uniform(-0.01, 0.3, k)
        vh = rng.choice([1.6, 2.0], k)
        expected = separate(P, V, R, T, vh)
        *got, ok = separate_checked(P, V, R, T, vh)
        assert ok
        for e, g in zip(expected, got):
            assert e.dtype == g.dtype and e.shape == g.shape and e.tobytes() == g.tobytes()


def test_compiled_separation_flags_what_the_obstacles_would_refuse() -> None:
    """A non-finite output or a negative radius is flagged (the caller then checks and names it),
    and inputs the kernel is not compiled for go to the reference, unflagged."""
    P, V, R, vh = np.zeros((2, 3)), np.ones((2, 3)), np.array([0.1, 0.05]), np.array([1.6, 2.0])
    for T, radii in ((np.array([0.1, np.inf]), R), (np.array([0.1, np.nan]), R), (np.array([0.1, 0.1]), np.array([0.1, -1.0]))):
        *_, ok = separate_checked(P, V, radii, T, vh)
        assert not ok
    frozen = R.copy()
    frozen.setflags(write=False)
    strided = np.zeros((2, 6))[:, ::2]
    for args in ((P, V, frozen, np.array([0.1, 0.2]), vh), (P, V, R, 0.1, vh), (strided, V, R, np.array([0.1, 0.2]), vh),
                 (list(P), V, R, np.array([0.1, 0.2]), vh), (P, V, R, np.array([0.1, 0.2]), np.array([1, 2]))):
        *_, ok = separate_checked(*args)
        assert not ok
    *got, ok = separate_checked(P, V, frozen, np.array([0.1, 0.2]), vh)
    for e, g in zip(separate(P, V, frozen, np.array([0.1, 0.2]), vh), got):
        np.testing.assert_array_equal(e, g)
