"""Task trajectories of the paper's experiments (Table 1): position and velocity references.

The performance controller (Eq. 5) needs both ``p_d(t)`` and ``pdot_d(t)``; every trajectory
here returns the pair with the velocity derived analytically (never by finite differences), so
the feed-forward term is exact and ``pdot_d`` is the true time derivative of ``p_d``.

Table 1 uses four tasks: pick & place, circular X-Y, circular Y-Z and square. The paper gives no
dimensions; the defaults sit in the FR3's comfortable workspace in front of the base
(centre ``[0.45, 0, 0.45]`` m, 0.1 m radius / 0.2 m side, 8 s period: at most ~0.1 m/s, the
pace of a collaborative task, so the safety layer has something to do when a person comes close).

All trajectories are periodic (``hold`` trivially) and accept any finite ``t``; ``sample`` maps
it into ``[0, period)``. Each class has ``from_config(dict)``; ``trajectory_from_config`` picks
the class from ``cfg["type"]``. Bad fields raise ``ValueError`` naming the field
(``"trajectory.radius must be > 0 m, got -1"``, the ranges declared beside each field).

Formulas (``w = 2 pi / T``, ``c`` the centre, ``r`` the radius):

* ``circle_xy``: ``p = c + r [cos wt, sin wt, 0]``, ``pdot = r w [-sin wt, cos wt, 0]``.
* ``circle_yz``: ``p = c + r [0, cos wt, sin wt]``, ``pdot = r w [0, -sin wt, cos wt]``.
* ``square``: the perimeter ``4 s`` travelled at constant speed ``4 s / T``; position
  piecewise linear (C0 at the corners), velocity piecewise constant (right-continuous).
* ``pick_place``: dwell at pick, then pick -> up -> over -> down -> place, dwell at place, and
  the same path back. Each of the three legs follows the minimum-jerk time law
  ``s(u) = 10u^3 - 15u^4 + 6u^5`` (``s' = 30u^2 (1-u)^2``), so velocity and acceleration are
  continuous everywhere and zero at each stop and corner (the path has right angles).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Protocol

import numpy as np

from shared.config_errors import check_keys
from shared.config_fields import bounded, check_bounds

#: Default workspace centre (m, base frame): in front of the FR3, at a comfortable height.
DEFAULT_CENTER: tuple[float, float, float] = (0.45, 0.0, 0.45)
DEFAULT_RADIUS = 0.1
DEFAULT_SIZE = 0.2
DEFAULT_PERIOD = 8.0
DEFAULT_PICK: tuple[float, float, float] = (0.45, -0.2, 0.3)
DEFAULT_PLACE: tuple[float, float, float] = (0.45, 0.2, 0.3)
DEFAULT_LIFT = 0.15
DEFAULT_DWELL = 0.2

#: Plane name -> the two base-frame axes (u, v) that span it, in the order the motion uses.
PLANES: dict[str, tuple[int, int]] = {"xy": (0, 1), "yz": (1, 2), "xz": (0, 2)}


class Trajectory(Protocol):
    """``sample(t) -> (p (3,), pdot (3,))``; ``period`` in s (``math.inf`` for ``hold``)."""

    type_name: ClassVar[str]

    @property
    def period(self) -> float: ...

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]: ...


# -- validation helpers ------------------------------------------------------------------------
def _point(value: Any, name: str) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"trajectory.{name} must be 3 numbers [x, y, z], got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"trajectory.{name} must be 3 finite numbers [x, y, z], got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _set(obj: object, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)  # normalising fields of a frozen dataclass


def _check_numbers(obj: object, *names: str) -> None:
    """The declared ranges (``trajectory.radius must be > 0 m, got -1``), then ``names`` as floats."""
    check_bounds(obj, "trajectory.")
    for name in names:
        _set(obj, name, float(getattr(obj, name)))


def _from_config(cls: type, cfg: Mapping[str, Any]):
    """Shared ``from_config``: reject unknown fields and a mismatched type, default the rest."""
    if not isinstance(cfg, Mapping):
        raise ValueError(f"trajectory must be a mapping, got {type(cfg).__name__}")
    names = [f.name for f in fields(cls) if f.init]
    check_keys(cfg, ["type", *names], "trajectory", source=f"for type {cls.type_name!r}")
    kind = cfg.get("type", cls.type_name)
    if kind != cls.type_name:
        raise ValueError(f"trajectory.type is {kind!r}, expected {cls.type_name!r}")
    return cls(**{k: v for k, v in cfg.items() if k != "type"})  # __post_init__ validates


def _time(t: float) -> float:
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"t must be finite, got {t}")
    return t


def _phase(t: float, period: float) -> float:
    """``t`` folded into ``[0, period)``."""
    tau = _time(t) % period
    return 0.0 if tau >= period else tau  # float rounding can give exactly ``period``


def _min_jerk(u: float) -> tuple[float, float]:
    """Minimum-jerk blend ``s(u) = 10u^3 - 15u^4 + 6u^5`` and ``ds/du`` on ``u in [0, 1]``."""
    u = min(max(u, 0.0), 1.0)
    u2 = u * u
    return u2 * u * (10.0 - 15.0 * u + 6.0 * u2), 30.0 * u2 * (1.0 - u) ** 2


# -- trajectories ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Hold:
    """Stay at ``position`` (zero velocity)."""

    type_name: ClassVar[str] = "hold"
    position: tuple[float, float, float] = DEFAULT_CENTER

    def __post_init__(self) -> None:
        _set(self, "position", _point(self.position, "position"))

    @property
    def period(self) -> float:
        return math.inf

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "Hold":
        return _from_config(cls, cfg)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        _time(t)
        return np.array(self.position, dtype=float), np.zeros(3)


@dataclass(frozen=True)
class _Circle:
    """Circle of ``radius`` about ``center`` in the plane of axes ``_axes``, one turn per ``period``.

    Starts at ``center + radius * e_u`` and turns from ``e_u`` towards ``e_v``.
    """

    type_name: ClassVar[str] = ""
    _axes: ClassVar[tuple[int, int]] = (0, 1)
    center: tuple[float, float, float] = DEFAULT_CENTER
    radius: float = bounded(DEFAULT_RADIUS, gt=0.0, unit="m")
    period: float = bounded(DEFAULT_PERIOD, gt=0.0, unit="s")

    def __post_init__(self) -> None:
        _set(self, "center", _point(self.center, "center"))
        _check_numbers(self, "radius", "period")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]):
        return _from_config(cls, cfg)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        w = 2.0 * math.pi / self.period
        angle = w * _phase(t, self.period)
        c, s = math.cos(angle), math.sin(angle)
        u, v = self._axes
        p = np.array(self.center, dtype=float)
        pdot = np.zeros(3)
        p[u] += self.radius * c
        p[v] += self.radius * s
        pdot[u] = -self.radius * w * s
        pdot[v] = self.radius * w * c
        return p, pdot


@dataclass(frozen=True)
class CircleXY(_Circle):
    """Circle in the horizontal X-Y plane (Table 1, "Circular X-Y")."""

    type_name: ClassVar[str] = "circle_xy"
    _axes: ClassVar[tuple[int, int]] = PLANES["xy"]


@dataclass(frozen=True)
class CircleYZ(_Circle):
    """Circle in the vertical Y-Z plane (Table 1, "Circular Y-Z")."""

    type_name: ClassVar[str] = "circle_yz"
    _axes: ClassVar[tuple[int, int]] = PLANES["yz"]


@dataclass(frozen=True)
class Square:
    """Square of side ``size`` about ``center`` in ``plane``, perimeter at constant speed.

    Corners in plane coordinates ``(u, v)``, visited in order from ``t = 0``:
    ``(+h, -h) -> (+h, +h) -> (-h, +h) -> (-h, -h) -> back``, with ``h = size / 2``.
    Exactly at a corner the velocity is that of the leg that starts there.
    """

    type_name: ClassVar[str] = "square"
    center: tuple[float, float, float] = DEFAULT_CENTER
    size: float = bounded(DEFAULT_SIZE, gt=0.0, unit="m")
    period: float = bounded(DEFAULT_PERIOD, gt=0.0, unit="s")
    plane: str = bounded("xy", choices=tuple(sorted(PLANES)))

    _CORNERS: ClassVar[tuple[tuple[float, float], ...]] = ((1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0))

    def __post_init__(self) -> None:
        _set(self, "center", _point(self.center, "center"))
        _check_numbers(self, "size", "period")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "Square":
        return _from_config(cls, cfg)

    @property
    def speed(self) -> float:
        """Constant path speed (m/s): perimeter over period."""
        return 4.0 * self.size / self.period

    def corners(self) -> np.ndarray:
        """The four corners (4, 3) in the order they are visited."""
        u, v = PLANES[self.plane]
        signs = np.array(self._CORNERS)
        out = np.tile(np.array(self.center, dtype=float), (4, 1))
        out[:, u] += 0.5 * self.size * signs[:, 0]
        out[:, v] += 0.5 * self.size * signs[:, 1]
        return out

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        leg_time = self.period / 4.0
        tau = _phase(t, self.period)
        k = min(int(tau // leg_time), 3)
        frac = (tau - k * leg_time) / leg_time
        corners = self.corners()
        a, b = corners[k], corners[(k + 1) % 4]
        return a + frac * (b - a), (b - a) / leg_time


@dataclass(frozen=True)
class PickPlace:
    """Pick & place (Table 1): dwell, pick -> up -> over -> down -> place, dwell, and back.

    The transfer runs at height ``max(pick_z, place_z) + lift``. ``dwell`` is the fraction of the
    period spent standing still, split equally between pick and place; the rest is split equally
    between the outbound and return transfers, and each transfer among its three legs in
    proportion to their lengths (equal peak speed ``1.875 L / t_leg`` on every leg).
    """

    type_name: ClassVar[str] = "pick_place"
    pick: tuple[float, float, float] = DEFAULT_PICK
    place: tuple[float, float, float] = DEFAULT_PLACE
    lift: float = bounded(DEFAULT_LIFT, gt=0.0, unit="m")
    period: float = bounded(DEFAULT_PERIOD, gt=0.0, unit="s")
    #: Fraction of the period standing still.
    dwell: float = bounded(DEFAULT_DWELL, ge=0.0, lt=1.0)
    # Derived once in __post_init__: segment start times, durations, end points.
    _starts: np.ndarray = field(init=False, repr=False, compare=False)
    _durations: np.ndarray = field(init=False, repr=False, compare=False)
    _segments: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _set(self, "pick", _point(self.pick, "pick"))
        _set(self, "place", _point(self.place, "place"))
        _check_numbers(self, "lift", "period", "dwell")
        if math.hypot(self.place[0] - self.pick[0], self.place[1] - self.pick[1]) < 1e-6:
            raise ValueError("trajectory.place must differ from trajectory.pick in x or y")
        w = self.waypoints()
        lengths = np.linalg.norm(np.diff(w, axis=0), axis=1)
        transfer = 0.5 * self.period * (1.0 - self.dwell)
        rest = 0.5 * self.period * self.dwell
        legs = transfer * lengths / lengths.sum()
        durations = np.array([rest, *legs, rest, *legs[::-1]])
        order = [(0, 0), (0, 1), (1, 2), (2, 3), (3, 3), (3, 2), (2, 1), (1, 0)]
        _set(self, "_durations", durations)
        _set(self, "_starts", np.concatenate([[0.0], np.cumsum(durations)[:-1]]))
        _set(self, "_segments", np.array([[w[i], w[j]] for i, j in order]))

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "PickPlace":
        return _from_config(cls, cfg)

    def waypoints(self) -> np.ndarray:
        """pick, above pick, above place, place (4, 3)."""
        pick, place = np.array(self.pick, dtype=float), np.array(self.place, dtype=float)
        z = max(pick[2], place[2]) + self.lift
        return np.array([pick, [pick[0], pick[1], z], [place[0], place[1], z], place])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        tau = _phase(t, self.period)
        k = int(np.searchsorted(self._starts, tau, side="right")) - 1
        k = min(max(k, 0), 7)
        a, b = self._segments[k]
        duration = self._durations[k]
        if duration <= 0.0 or k in (0, 4):  # dwell (possibly of zero length)
            return a.copy(), np.zeros(3)
        s, ds = _min_jerk((tau - self._starts[k]) / duration)
        return a + s * (b - a), (ds / duration) * (b - a)


TRAJECTORIES: dict[str, type] = {
    cls.type_name: cls for cls in (Hold, CircleXY, CircleYZ, Square, PickPlace)
}


def trajectory_from_config(cfg: Mapping[str, Any]) -> Trajectory:
    """Build the trajectory named by ``cfg["type"]`` (see ``TRAJECTORIES``) and validate it."""
    if not isinstance(cfg, Mapping):
        raise ValueError(f"trajectory must be a mapping, got {type(cfg).__name__}")
    kind = cfg.get("type")
    if kind not in TRAJECTORIES:
        raise ValueError(f"trajectory.type must be one of {sorted(TRAJECTORIES)}, got {kind!r}")
    factory: Callable[[Mapping[str, Any]], Trajectory] = TRAJECTORIES[kind].from_config
    return factory(cfg)
