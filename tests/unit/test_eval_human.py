"""The simulated person of Table 1 / Figs. 7-10 (hcbf.eval.human)."""

from __future__ import annotations

import numpy as np
import pytest

from hcbf.eval.human import HandMotion, HeadMotion, SimulatedPerson, person_motions

DT = 0.01


def _drive(person: SimulatedPerson, target_fn, seconds: float = 30.0):
    head, hand = [], []
    for k in range(1, int(round(seconds / DT)) + 1):
        t = k * DT
        person.advance(t, DT, target_fn(t))
        head.append((*person.head, *person.head_vel))
        hand.append((*person.hand, *person.hand_vel))
    return np.array(head), np.array(hand)


def _tool(t: float) -> np.ndarray:
    """A tool moving fast on a circle (faster than any task) to stress the caps."""
    return np.array([0.45 + 0.15 * np.cos(2.0 * t), 0.15 * np.sin(2.0 * t), 0.45])


@pytest.mark.parametrize("seed", range(6))
def test_speeds_stay_within_iso_13855(seed):
    head, hand = _drive(SimulatedPerson(seed), _tool)
    v_head = np.linalg.norm(head[:, 3:], axis=1)
    v_hand = np.linalg.norm(hand[:, 3:], axis=1)
    assert v_head.max() <= 1.6 + 1e-9
    assert v_hand.max() <= 2.0 + 1e-9
    # reported velocity is the displacement over the step
    assert np.allclose(np.diff(hand[:, :3], axis=0) / DT, hand[1:, 3:], atol=1e-9)


def test_person_reaches_pauses_and_leans_in():
    target = np.array([0.45, 0.0, 0.45])
    person = SimulatedPerson(1)
    head0 = np.linalg.norm(person.head - target)
    head, hand = _drive(person, lambda t: target, 40.0)
    d_hand = np.linalg.norm(hand[:, :3] - target, axis=1)
    d_head = np.linalg.norm(head[:, :3] - target, axis=1)
    modes = {(p, m) for _, p, m in person.log}
    assert {("hand", "reach"), ("hand", "hold"), ("hand", "retract"), ("hand", "pause"), ("head", "lean")} <= modes
    assert d_hand.min() < 0.35  # reaches towards the tool
    assert d_head.min() < head0 - 0.05  # leans in
    assert d_head.min() >= 0.3 - 0.02  # ... but not closer than head_min_distance (plus sway)
    still = np.linalg.norm(hand[:, 3:], axis=1) < 0.05
    assert still.mean() > 0.2  # pauses and holds
    assert (~still).mean() > 0.1  # and moves
    # the hand never leaves its reach from the (moving) shoulder by more than the sway
    assert np.all(hand[:, 2] > 0.0)  # above the table


def test_deterministic_given_the_seed_and_different_across_seeds():
    a = _drive(SimulatedPerson(7), _tool, 10.0)
    b = _drive(SimulatedPerson(7), _tool, 10.0)
    c = _drive(SimulatedPerson(8), _tool, 10.0)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.allclose(a[1], c[1])


def test_motion_interface_shares_one_person_per_step():
    head, hand = person_motions(3)
    assert isinstance(head, HeadMotion) and isinstance(hand, HandMotion)
    assert head.person is hand.person
    target = np.array([0.45, 0.0, 0.45])
    p1, v1 = head.step(0.01, DT, target)
    q1, w1 = hand.step(0.01, DT, target)  # same t: the person is not advanced twice
    p2, _ = head.step(0.01, DT, target)
    assert np.array_equal(p1, p2)
    assert p1.shape == (3,) and v1.shape == (3,) and q1.shape == (3,) and w1.shape == (3,)
    with pytest.raises(ValueError):
        head.step(0.02, DT, None)


def test_person_drives_the_closed_loop():
    """The person plugs into hcbf.sim as the head (strict) and hand (relaxed) obstacles."""
    from hcbf.eval.common import fr3_ee_model
    from hcbf.eval.config import DEFAULTS
    from hcbf.eval.table1 import person_scenario
    from hcbf.sim import run_simulation

    t1 = DEFAULTS["table1"]
    sc = person_scenario(t1, DEFAULTS["human"], {"type": "circle_xy"}, seed=2, traj_index=1, duration=1.0)
    seen = []
    res = run_simulation(sc, "hcbf", seed=2, model=fr3_ee_model(t1["ee_radius"]),
                         on_step=lambda r: seen.append(r.obstacles.positions.copy()))
    assert [o["name"] for o in res.obstacles] == ["head", "hand"]
    assert len(seen) == 100 and not np.allclose(seen[0], seen[-1])  # the person moved
