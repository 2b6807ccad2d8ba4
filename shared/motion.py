"""Obstacle (body-part) motion models for simulated people.

Each model is a small stateful object with ``step(t, dt, target) -> (position, velocity)``
that advances the model over the interval ``[t - dt, t]`` and returns its state at time ``t``
(the end of the interval): the time-driven models evaluate at ``t``, the spring-damper
integrates one step of ``dt``. ``target`` is the robot end-effector position (only the
spring-damper uses it). Models are
built from scenario config dicts with ``motion_from_config``.

* ``static``: never moves.
* ``linear``: constant velocity from ``start``.
* ``waypoints``: piecewise-linear through timed points ``[[t, x, y, z], ...]`` (holds the last).
* ``spring_damper``: the paper's Eq. 17, ``v = k (p_ee - p_obs) - b v_obs`` with the norm of
  ``v`` clipped to ``vmax`` (the obstacle chases the end effector).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared.config_errors import check_keys
from shared.config_fields import bounded, check_bounds


def _vec3(cfg: dict, key: str, where: str) -> np.ndarray:
    if key not in cfg:
        raise ValueError(f"{where}.{key} is required")
    try:
        v = np.asarray(cfg[key], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}.{key} must be 3 numbers, got {cfg[key]!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{where}.{key} must be 3 finite numbers, got {cfg[key]!r}")
    return v


def _number(cfg: dict, key: str, where: str) -> float:
    """A required number (its range is declared on the model's field)."""
    if key not in cfg:
        raise ValueError(f"{where}.{key} is required")
    try:
        return float(cfg[key])
    except (TypeError, ValueError):
        raise ValueError(f"{where}.{key} must be a number, got {cfg[key]!r}") from None


@dataclass
class Static:
    start: np.ndarray

    def step(self, t: float, dt: float, target: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self.start.copy(), np.zeros(3)


@dataclass
class Linear:
    start: np.ndarray
    velocity: np.ndarray

    def step(self, t: float, dt: float, target: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self.start + self.velocity * t, self.velocity.copy()


@dataclass
class Waypoints:
    times: np.ndarray  # (w,) increasing
    points: np.ndarray  # (w, 3)

    def step(self, t: float, dt: float, target: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        times, points = self.times, self.points
        if t <= times[0]:
            return points[0].copy(), np.zeros(3)
        if t >= times[-1]:
            return points[-1].copy(), np.zeros(3)
        k = int(np.searchsorted(times, t, side="right")) - 1
        span = times[k + 1] - times[k]
        s = (t - times[k]) / span
        vel = (points[k + 1] - points[k]) / span
        return points[k] + s * (points[k + 1] - points[k]), vel


@dataclass
class SpringDamper:
    """Eq. 17: the obstacle is pulled towards the end effector, speed capped at ``vmax``."""

    start: np.ndarray
    k: float = bounded(gt=0.0, unit="1/s")
    b: float = bounded(ge=0.0)
    vmax: float = bounded(gt=0.0, unit="m/s")
    position: np.ndarray = field(init=False)
    velocity: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.position = np.array(self.start, dtype=float)
        self.velocity = np.zeros(3)

    def step(self, t: float, dt: float, target: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        if target is None:
            raise ValueError("spring_damper motion needs the end-effector position")
        v = self.k * (np.asarray(target, dtype=float) - self.position) - self.b * self.velocity
        speed = float(np.linalg.norm(v))
        if speed > self.vmax:
            v *= self.vmax / speed
        self.velocity = v
        self.position = self.position + v * dt
        return self.position.copy(), self.velocity.copy()


MOTIONS = ("static", "linear", "waypoints", "spring_damper")
#: The keys each motion type accepts (besides ``type``); anything else is an error.
MOTION_KEYS: dict[str, tuple[str, ...]] = {
    "static": ("start",),
    "linear": ("start", "velocity"),
    "waypoints": ("points",),
    "spring_damper": ("start", "k", "b", "vmax"),
}


def motion_from_config(cfg: dict[str, Any], where: str = "motion"):
    """Build a motion model from ``{type: ..., ...}``; errors name the bad field."""
    if not isinstance(cfg, dict):
        raise ValueError(f"{where} must be a mapping with a 'type'")
    kind = cfg.get("type")
    if kind in MOTION_KEYS:
        check_keys(cfg, ("type", *MOTION_KEYS[kind]), where, source=f"for motion type {kind!r}")
    if kind == "static":
        return Static(_vec3(cfg, "start", where))
    if kind == "linear":
        return Linear(_vec3(cfg, "start", where), _vec3(cfg, "velocity", where))
    if kind == "waypoints":
        raw = cfg.get("points")
        try:
            arr = np.asarray(raw, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{where}.points must be a list of [t, x, y, z]") from None
        if arr.ndim != 2 or arr.shape[1] != 4 or arr.shape[0] < 1 or not np.all(np.isfinite(arr)):
            raise ValueError(f"{where}.points must be a non-empty list of [t, x, y, z]")
        if np.any(np.diff(arr[:, 0]) <= 0):
            raise ValueError(f"{where}.points times must be strictly increasing")
        return Waypoints(arr[:, 0].copy(), arr[:, 1:].copy())
    if kind == "spring_damper":
        model = SpringDamper(_vec3(cfg, "start", where), *(_number(cfg, key, where) for key in ("k", "b", "vmax")))
        check_bounds(model, f"{where}.")
        return model
    raise ValueError(f"{where}.type must be one of {', '.join(MOTIONS)}; got {kind!r}")
