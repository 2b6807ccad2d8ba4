"""A simulated person for Table 1 and Figs. 7-10: head and hand near the robot's tool.

The paper's Table 1 / Fig. 10 runs had a real person "instructed to vary the position of their
head and hand randomly" near the end effector. We cannot record a person here, so this module
simulates one, standing across the table from the robot (robot base frame, +x towards the
person, z = 0 the table top):

* **Hand**: rests at the table edge, pauses (``hand_pause`` s), then *reaches towards the tool*
  (the end effector, re-aimed every step like a visually guided reach) with a minimum-jerk
  profile of random peak speed, stops at a random intended surface gap (sometimes meaning to
  touch it), holds (``hand_hold`` s; following the moving tool slowly with probability
  ``hand_follow``), and retracts. The reach is limited to ``arm_reach`` from the shoulder.
* **Head**: upright for a while (``head_pause``), then *leans in* towards the tool (random
  depth and speed, never closer than ``head_min_distance``, at most ``lean_max`` from
  upright), holds while looking at the tool, and straightens up. A reach also starts a lean
  with probability ``head_with_reach``.
* **Torso**: shifts its weight sideways now and then (slow minimum-jerk steps); head, shoulder
  and resting hand move with it. Small postural sway on head and hand.
* **Speed limits** (ISO 13855 approach speeds): every step the head moves at most
  ``v_body_max`` (1.6 m/s) and the hand at most ``v_hand_max`` (2.0 m/s) in the world frame,
  enforced on the displacement itself, so the reported velocity (displacement / dt) obeys them.

``HeadMotion`` and ``HandMotion`` have the obstacle-motion interface of ``shared.motion``:
``step(t, dt, target) -> (position, velocity)``, advancing over ``[t - dt, t]``; ``target`` is
the end-effector position. Both views share one ``SimulatedPerson`` (advanced once per time
step, whichever view is asked first). Everything is drawn from one seeded generator, so a run
is reproducible from its seed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hcbf.eval.config import DEFAULTS


def _min_jerk(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else fallback


def _cap(delta: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(delta))
    return delta * (limit / n) if n > limit else delta


class _Move:
    """Minimum-jerk move from ``start`` towards a (possibly moving) goal over ``duration``."""

    def __init__(self, start: np.ndarray, t0: float, duration: float, goal: Callable[[np.ndarray], np.ndarray]):
        self.start = np.array(start, dtype=float)
        self.t0 = t0
        self.duration = max(duration, 1e-3)
        self.goal = goal

    def at(self, t: float, target: np.ndarray) -> tuple[np.ndarray, bool]:
        u = (t - self.t0) / self.duration
        return self.start + _min_jerk(u) * (self.goal(target) - self.start), u >= 1.0


class SimulatedPerson:
    """Head and one hand of a person across the table; see the module docstring."""

    def __init__(self, seed: int | np.random.SeedSequence, config: dict[str, Any] | None = None,
                 hand_contact: float = 0.16, head_contact: float = 0.22) -> None:
        """``hand_contact`` / ``head_contact``: centre distance (m) at which that part touches the
        tool sphere (sum of the radii); the hand's intended gap is measured from it."""
        c = dict(DEFAULTS["human"])
        c.update(config or {})
        self.c = c
        self.rng = np.random.default_rng(seed)
        self.hand_contact = float(hand_contact)
        self.head_contact = float(head_contact)
        r = self.rng
        self.torso = np.array([r.uniform(*c["stand_x"]), r.uniform(*c["stand_y"]), 0.0])
        self.head_offset = np.asarray(c["head_offset"], dtype=float)
        self.shoulder_offset = np.asarray(c["shoulder_offset"], dtype=float)
        self.hand_rest_offset = np.asarray(c["hand_rest_offset"], dtype=float)
        self.t = 0.0
        self.head = self.head_up()
        self.hand = self.hand_rest()
        self.head_vel = np.zeros(3)
        self.hand_vel = np.zeros(3)
        self._hand_des = self.hand.copy()
        self._head_des = self.head.copy()
        # State machines: (mode, end time, move or None).
        self.hand_mode, self.hand_until, self.hand_move = "pause", r.uniform(*c["hand_pause"]), None
        self.head_mode, self.head_until, self.head_move = "pause", r.uniform(*c["head_pause"]), None
        self.hand_follow = False
        self.torso_move: _Move | None = None
        self.next_shift = r.uniform(*c["shift_interval"])
        freqs = r.uniform(*c["sway_frequency"], size=6)
        phases = r.uniform(0, 2 * np.pi, size=6)
        self._sway = (freqs, phases)
        self.log: list[tuple[float, str, str]] = []  # (t, part, mode) transitions, for tests/plots

    # -- body geometry ---------------------------------------------------------------------
    def head_up(self) -> np.ndarray:
        return self.torso + self.head_offset

    def shoulder(self) -> np.ndarray:
        return self.torso + self.shoulder_offset

    def hand_rest(self) -> np.ndarray:
        return self.torso + self.hand_rest_offset

    def _sway_vec(self, t: float, k: int) -> np.ndarray:
        f, ph = self._sway
        a = self.c["sway_amplitude"]
        i = 3 * k
        return a * np.array([np.sin(2 * np.pi * f[i] * t + ph[i]), np.sin(2 * np.pi * f[i + 1] * t + ph[i + 1]),
                             0.5 * np.sin(2 * np.pi * f[i + 2] * t + ph[i + 2])])

    # -- goals -----------------------------------------------------------------------------
    def _reach_goal(self, gap: float, approach_from: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        def goal(target: np.ndarray) -> np.ndarray:
            target = np.asarray(target, dtype=float)
            d = self.hand_contact + gap
            g = target + d * _unit(approach_from - target, np.array([1.0, 0.0, 0.0]))
            s = self.shoulder()
            reach = float(self.c["arm_reach"])
            if np.linalg.norm(g - s) > reach:
                g = s + reach * _unit(g - s, np.array([-1.0, 0.0, 0.0]))
            g[2] = max(g[2], 0.03)
            return g

        return goal

    def _lean_goal(self, depth: float) -> Callable[[np.ndarray], np.ndarray]:
        def goal(target: np.ndarray) -> np.ndarray:
            up = self.head_up()
            target = np.asarray(target, dtype=float)
            to_tool = target - up
            dist = float(np.linalg.norm(to_tool))
            direction = _unit(to_tool, np.array([-1.0, 0.0, 0.0]))
            move = min(depth, float(self.c["lean_max"]), max(0.0, dist - float(self.c["head_min_distance"])))
            return up + move * direction

        return goal

    def _duration(self, length: float, peak_speed: float) -> float:
        return max(0.25, 1.875 * length / max(peak_speed, 1e-6))  # min-jerk peak = 1.875 L / T

    # -- state machines --------------------------------------------------------------------
    def _set_hand(self, mode: str, t: float, until: float, move: _Move | None = None) -> None:
        self.hand_mode, self.hand_until, self.hand_move = mode, until, move
        self.log.append((t, "hand", mode))

    def _set_head(self, mode: str, t: float, until: float, move: _Move | None = None) -> None:
        self.head_mode, self.head_until, self.head_move = mode, until, move
        self.log.append((t, "head", mode))

    def _start_lean(self, t: float, target: np.ndarray) -> None:
        c, r = self.c, self.rng
        goal = self._lean_goal(r.uniform(*c["head_lean_depth"]))
        length = float(np.linalg.norm(goal(target) - self._head_des))
        T = self._duration(length, r.uniform(*c["head_lean_speed"]))
        self._set_head("lean", t, t + T, _Move(self._head_des, t, T, goal))

    def _hand_step(self, t: float, dt: float, target: np.ndarray) -> np.ndarray:
        c, r = self.c, self.rng
        mode = self.hand_mode
        if mode == "pause" and t >= self.hand_until:
            gap = r.uniform(*c["hand_gap"])
            goal = self._reach_goal(gap, self.shoulder())
            length = float(np.linalg.norm(goal(target) - self._hand_des))
            T = self._duration(length, r.uniform(*c["hand_reach_speed"]))
            self._set_hand("reach", t, t + T, _Move(self._hand_des, t, T, goal))
            if self.head_mode == "pause" and r.random() < c["head_with_reach"]:
                self._start_lean(t, target)
        elif mode == "reach" and t >= self.hand_until:
            self.hand_follow = bool(r.random() < c["hand_follow"])
            goal = self.hand_move.goal
            self._set_hand("hold", t, t + r.uniform(*c["hand_hold"]), _Move(self._hand_des, t, 1.0, goal))
        elif mode == "hold" and t >= self.hand_until:
            length = float(np.linalg.norm(self.hand_rest() - self._hand_des))
            T = self._duration(length, r.uniform(*c["hand_retract_speed"]))
            self._set_hand("retract", t, t + T, _Move(self._hand_des, t, T, lambda _t: self.hand_rest()))
        elif mode == "retract" and t >= self.hand_until:
            self._set_hand("pause", t, t + r.uniform(*c["hand_pause"]))
        mode = self.hand_mode
        if mode == "pause":
            return self.hand_rest()
        if mode == "hold":
            if not self.hand_follow:
                return self._hand_des
            goal = self.hand_move.goal(target)
            return self._hand_des + _cap(goal - self._hand_des, c["hand_follow_speed"] * dt)
        pos, _ = self.hand_move.at(t, target)
        return pos

    def _head_step(self, t: float, dt: float, target: np.ndarray) -> np.ndarray:
        c, r = self.c, self.rng
        mode = self.head_mode
        if mode == "pause" and t >= self.head_until:
            self._start_lean(t, target)
        elif mode == "lean" and t >= self.head_until:
            self._set_head("hold", t, t + r.uniform(*c["head_hold"]), self.head_move)
        elif mode == "hold" and t >= self.head_until:
            length = float(np.linalg.norm(self.head_up() - self._head_des))
            T = self._duration(length, r.uniform(*c["head_lean_speed"]))
            self._set_head("back", t, t + T, _Move(self._head_des, t, T, lambda _t: self.head_up()))
        elif mode == "back" and t >= self.head_until:
            self._set_head("pause", t, t + r.uniform(*c["head_pause"]))
        mode = self.head_mode
        if mode == "pause":
            return self.head_up()
        if mode == "hold":  # keep looking at the (moving) tool, slowly
            goal = self.head_move.goal(target)
            return self._head_des + _cap(goal - self._head_des, 0.2 * dt)
        pos, _ = self.head_move.at(t, target)
        return pos

    def _torso_step(self, t: float) -> None:
        c, r = self.c, self.rng
        if self.torso_move is None and t >= self.next_shift:
            y = r.uniform(*c["shift_y"])
            goal = np.array([self.torso[0], y, 0.0])
            T = self._duration(abs(y - self.torso[1]), r.uniform(*c["shift_speed"]))
            self.torso_move = _Move(self.torso, t, T, lambda _t, g=goal: g)
        if self.torso_move is not None:
            self.torso, done = self.torso_move.at(t, self.torso)
            if done:
                self.torso_move = None
                self.next_shift = t + r.uniform(*c["shift_interval"])

    # -- public ----------------------------------------------------------------------------
    def advance(self, t: float, dt: float, target: np.ndarray) -> None:
        """Advance to time ``t`` (no-op if already there); ``target`` = end-effector position."""
        if t <= self.t + 1e-9:
            return
        target = np.asarray(target, dtype=float)
        self._torso_step(t)
        self._hand_des = self._hand_step(t, dt, target)
        self._head_des = self._head_step(t, dt, target)
        hand = self._hand_des + self._sway_vec(t, 0)
        head = self._head_des + self._sway_vec(t, 1)
        new_hand = self.hand + _cap(hand - self.hand, self.c["v_hand_max"] * dt)
        new_head = self.head + _cap(head - self.head, self.c["v_body_max"] * dt)
        self.hand_vel = (new_hand - self.hand) / dt
        self.head_vel = (new_head - self.head) / dt
        self.hand, self.head = new_hand, new_head
        self.t = t

    def state(self, part: str) -> tuple[np.ndarray, np.ndarray]:
        if part == "head":
            return self.head.copy(), self.head_vel.copy()
        if part == "hand":
            return self.hand.copy(), self.hand_vel.copy()
        raise ValueError(f"part must be 'head' or 'hand', got {part!r}")


class _PartMotion:
    part = ""

    def __init__(self, person: SimulatedPerson) -> None:
        self.person = person

    def step(self, t: float, dt: float, target: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        if target is None:
            raise ValueError(f"{type(self).__name__} needs the end-effector position")
        self.person.advance(t, dt, target)
        return self.person.state(self.part)


class HeadMotion(_PartMotion):
    """The person's head (strict, priority 0 in Table 1): leans in towards the tool."""

    part = "head"


class HandMotion(_PartMotion):
    """The person's hand (relaxed, priority 1 in Table 1): reaches for the tool."""

    part = "hand"


def person_motions(seed, config: dict | None = None, hand_contact: float = 0.16,
                   head_contact: float = 0.22) -> list[_PartMotion]:
    """``[HeadMotion, HandMotion]`` of one new simulated person."""
    person = SimulatedPerson(seed, config, hand_contact=hand_contact, head_contact=head_contact)
    return [HeadMotion(person), HandMotion(person)]
