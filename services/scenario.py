"""Scenario files: the task, the people (obstacle spheres and their motion) and the filter.

A scenario is YAML or JSON (see the README for the format)::

    duration: 20.0          # s
    dt: 0.01                # s
    trajectory: {type: circle_xy, center: [0.45, 0.0, 0.45], radius: 0.1, period: 8.0}
    obstacles:
      - {name: head, priority: 0, radius: 0.1,
         motion: {type: spring_damper, start: [0.7, 0.2, 0.5], k: 4.0, b: 0.1, vmax: 0.15}}
    safety: {gamma: 1.0, beta: {1: 500}, performance_weight: 200, delta_max: {}}
    robot: {q0: [0, -0.3, 0, -2.2, 0, 2.0, 0.785],      # optional
            geometry: fr3_hand, tool: []}               # barrier geometry (docs/geometry.md)
    controller: {gain: 2.0}                             # optional
    environment: [{type: plane, name: table, normal: [0, 0, 1], point: [0, 0, 0]}]  # optional
    perception: {rate_hz: 30, latency_s: 0.1, noise_m: 0.005}   # optional, default ideal

Unknown keys are errors at every level the scenario defines (top level, ``obstacles[i]`` and
their ``motion``, ``trajectory``, ``robot``, ``controller``, ``environment`` entries,
``perception``; ``safety`` by ``services.safety.params``), naming the key path and the closest
known key: ``demo.yaml: unknown key 'duraton' (did you mean 'duration'?)``.

``easy``, ``medium`` and ``hard`` are built in: the paper's Table 2, three spheres red/blue/green at priorities 0/1/2 chasing the end effector with
the spring-damper of Eq. 17, started at a random distance (from the seed) clear of the robot.
Everything is validated before a run; errors name the offending field.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.controller.trajectories import trajectory_from_config
from services.safety.environment import Environment
from shared.config_errors import ConfigSyntaxError, UnknownKeyError, check_keys, parse_document
from shared.motion import motion_from_config

#: Default start configuration of the FR3 (end effector near [0.47, 0, 0.52]).
DEFAULT_Q0 = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)
DEFAULT_TRAJECTORY = {"type": "circle_xy", "center": [0.45, 0.0, 0.45], "radius": 0.1, "period": 8.0}

#: Table 2 of the paper: initial distance range (m), k, b, max speed (m/s).
TABLE2: dict[str, dict[str, Any]] = {
    "easy": {"distance": (0.75, 1.2), "k": 0.5, "b": 1.0, "vmax": 0.05},
    "medium": {"distance": (0.6, 0.9), "k": 2.0, "b": 0.2, "vmax": 0.10},
    "hard": {"distance": (0.3, 0.6), "k": 4.0, "b": 0.1, "vmax": 0.15},
}
#: The three spheres of Section 4.1. Their radii are not stated in the paper (our choice).
TABLE2_SPHERES = (("red", 0, 0.10), ("blue", 1, 0.07), ("green", 2, 0.05))
#: Section 4.1: gamma 1.0 for all, beta blue 500 / green 250, performance weight 200, no margin
#: (services.safety.params.PAPER_SAFETY).
TABLE2_SAFETY = {"gamma": 1.0, "beta": {1: 500.0, 2: 250.0}, "performance_weight": 200.0, "delta_max": {},
                 "epsilon": 0.0, "acceleration_aware": {}}
#: Barrier geometry of new scenarios / of the paper's built-in ones (shared.robot.geometry).
SCENARIO_GEOMETRY = "fr3_hand"
TABLE2_GEOMETRY = "paper"
PERCEPTION_KEYS = {"rate_hz": 0.0, "latency_s": 0.0, "noise_m": 0.0, "margin": "reaction"}
MARGIN_POLICIES = ("reaction", "legacy", "none")
BUILTIN = tuple(TABLE2)
#: The keys a scenario (and each of its sections with fixed keys) accepts.
SCENARIO_KEYS = ("name", "seed", "duration", "dt", "trajectory", "obstacles", "safety", "robot", "controller",
                 "environment", "perception")
OBSTACLE_KEYS = ("name", "priority", "radius", "motion")
ROBOT_KEYS = ("q0", "geometry", "tool")
CONTROLLER_KEYS = ("gain", "damping", "null_space_gain")  # services.controller.ik.PerformanceControllerConfig


class ScenarioError(ValueError):
    """A scenario is malformed; ``field`` names the offending entry, ``source`` the file (if any)."""

    def __init__(self, field_name: str, message: str, source: str | None = None) -> None:
        super().__init__(field_name, message)
        self.field = field_name
        self.message = message
        self.source = source

    def __str__(self) -> str:
        text = self.message
        if self.field and f"'{self.field}'" not in text:
            text = f"scenario field '{self.field}': {text}"
        return f"{self.source}: {text}" if self.source else text


def _sub_error(field_name: str, exc: ValueError) -> ScenarioError:
    """A section loader's error as a ScenarioError (an unknown key keeps its full path)."""
    if isinstance(exc, UnknownKeyError):
        return ScenarioError(exc.path, exc.message)
    return ScenarioError(field_name, str(exc))


@dataclass
class ObstacleSpec:
    name: str
    priority: int
    radius: float
    motion: dict[str, Any]


@dataclass
class Scenario:
    name: str
    duration: float
    dt: float
    trajectory: dict[str, Any]
    obstacles: list[ObstacleSpec]
    safety: dict[str, Any]
    q0: np.ndarray
    controller: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None
    geometry: str = SCENARIO_GEOMETRY
    tool: list = field(default_factory=list)
    environment: list = field(default_factory=list)
    #: The simulated perception chain (``hcbf.sim``): frame rate (0 = every step), latency,
    #: position noise (m, std), and the margin policy (reaction = wave 2's separation,
    #: legacy = the old step at 0.1 s, none). Defaults: ideal.
    perception: dict[str, Any] = field(default_factory=lambda: dict(PERCEPTION_KEYS))

    def make_motions(self) -> list:
        return [motion_from_config(o.motion, f"obstacles[{i}].motion") for i, o in enumerate(self.obstacles)]

    def filter_config(self, mode: str | None = None):
        """The ``FilterConfig`` of this scenario (``mode`` overrides the scenario's), built by the
        one builder the safety service uses too (``services.safety.params``)."""
        # Imported on first use: importing this module (services.perception.config does, for
        # BUILTIN) must not load the filter module and its QP solver.
        from services.safety.params import filter_config

        try:
            return filter_config(self.safety, mode=mode, where="safety")
        except ValueError as exc:
            raise ScenarioError("safety", str(exc).removeprefix("safety: ")) from None

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "duration": self.duration,
            "dt": self.dt,
            "trajectory": self.trajectory,
            "obstacles": [o.__dict__ for o in self.obstacles],
            "safety": self.safety,
            "robot": {"q0": [float(v) for v in self.q0], "geometry": self.geometry, "tool": self.tool},
            "controller": self.controller,
            "seed": self.seed,
            "environment": self.environment,
            "perception": self.perception,
        }


def _number(raw: dict, key: str, default: float | None, positive: bool = True) -> float:
    if key not in raw:
        if default is None:
            raise ScenarioError(key, "is required")
        return float(default)
    value = raw[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(key, f"must be a number, got {value!r}")
    value = float(value)
    if not np.isfinite(value) or (positive and value <= 0):
        raise ScenarioError(key, f"must be a finite number > 0, got {value}")
    return value


def _perception(raw: Any) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise ScenarioError("perception", "must be a mapping {rate_hz, latency_s, noise_m, margin}")
    check_keys(raw, PERCEPTION_KEYS, "perception", error=ScenarioError)
    out = dict(PERCEPTION_KEYS)
    for key in ("rate_hz", "latency_s", "noise_m"):
        if key in raw:
            value = raw[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value < 0:
                raise ScenarioError(f"perception.{key}", f"must be a finite number >= 0, got {value!r}")
            out[key] = float(value)
    margin = raw.get("margin", "reaction")
    if margin not in MARGIN_POLICIES:
        raise ScenarioError("perception.margin", f"must be one of {', '.join(MARGIN_POLICIES)}, got {margin!r}")
    out["margin"] = margin
    return out


def parse_scenario(raw: Any, name: str = "scenario") -> Scenario:
    """Validate a scenario mapping and build a ``Scenario``."""
    if not isinstance(raw, dict):
        raise ScenarioError("<root>", "a scenario must be a mapping")
    raw = copy.deepcopy(raw)
    check_keys(raw, SCENARIO_KEYS, error=ScenarioError)
    duration = _number(raw, "duration", 20.0)
    dt = _number(raw, "dt", 0.01)
    if dt > duration:
        raise ScenarioError("dt", f"must be <= duration ({duration})")
    trajectory = raw.get("trajectory", DEFAULT_TRAJECTORY)
    try:
        trajectory_from_config(trajectory)
    except ValueError as exc:
        raise _sub_error("trajectory", exc) from None
    obstacles_raw = raw.get("obstacles", [])
    if not isinstance(obstacles_raw, list):
        raise ScenarioError("obstacles", "must be a list")
    obstacles = []
    for i, o in enumerate(obstacles_raw):
        where = f"obstacles[{i}]"
        if not isinstance(o, dict):
            raise ScenarioError(where, "must be a mapping")
        check_keys(o, OBSTACLE_KEYS, where, error=ScenarioError)
        prio = o.get("priority", 0)
        if isinstance(prio, bool) or not isinstance(prio, int) or not 0 <= prio <= 15:
            raise ScenarioError(f"{where}.priority", f"must be an integer in [0, 15], got {prio!r}")
        radius = o.get("radius")
        if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not np.isfinite(radius) or radius < 0:
            raise ScenarioError(f"{where}.radius", f"must be a number >= 0, got {radius!r}")
        motion = o.get("motion")
        try:
            motion_from_config(motion, f"{where}.motion")
        except ValueError as exc:
            raise _sub_error(f"{where}.motion", exc) from None
        obstacles.append(ObstacleSpec(str(o.get("name", f"obstacle{i}")), int(prio), float(radius), motion))
    names = [o.name for o in obstacles]
    if len(set(names)) != len(names):
        raise ScenarioError("obstacles", f"names must be unique, got {names}")
    safety = raw.get("safety", {}) or {}
    if not isinstance(safety, dict):
        raise ScenarioError("safety", "must be a mapping")
    robot = raw.get("robot", {}) or {}
    if isinstance(robot, dict):
        check_keys(robot, ROBOT_KEYS, "robot", error=ScenarioError)
    q0 = np.asarray(robot.get("q0", DEFAULT_Q0), dtype=float) if isinstance(robot, dict) else None
    if q0 is None or q0.shape != (7,) or not np.all(np.isfinite(q0)):
        raise ScenarioError("robot.q0", "must be 7 finite joint angles")
    controller = raw.get("controller", {}) or {}
    if not isinstance(controller, dict):
        raise ScenarioError("controller", "must be a mapping")
    check_keys(controller, CONTROLLER_KEYS, "controller", error=ScenarioError)
    geometry = robot.get("geometry", SCENARIO_GEOMETRY) if isinstance(robot, dict) else SCENARIO_GEOMETRY
    tool = robot.get("tool", []) or [] if isinstance(robot, dict) else []
    try:
        from shared.robot.geometry import load_collision_model

        load_collision_model(str(geometry), tool)
    except ValueError as exc:
        raise ScenarioError("robot.geometry", str(exc)) from None
    environment = raw.get("environment", []) or []
    try:
        Environment.from_config(environment, "environment")
    except ValueError as exc:
        raise _sub_error("environment", exc) from None
    perception = _perception(raw.get("perception", {}) or {})
    scenario = Scenario(
        name=str(raw.get("name", name)),
        duration=duration,
        dt=dt,
        trajectory=trajectory,
        obstacles=obstacles,
        safety=safety,
        q0=q0,
        controller=controller,
        seed=raw.get("seed"),
        geometry=str(geometry),
        tool=list(tool),
        environment=list(environment),
        perception=perception,
    )
    scenario.filter_config()  # validates the safety section
    return scenario


#: Smallest surface gap (m) between a Table 2 sphere's start and every robot sphere.
START_CLEARANCE = 0.02


def clear_of_robot(kin, start: np.ndarray, radius: float) -> bool:
    """Whether a sphere at ``start`` is at least ``START_CLEARANCE`` from every robot sphere of
    ``kin`` (the Table 2 starts and their variants, ``hcbf.eval.common``)."""
    gap = np.linalg.norm(kin.sphere_positions - start, axis=1) - kin.sphere_radii - radius
    return bool(gap.min() > START_CLEARANCE)


def builtin_scenario(name: str, seed: int, duration: float = 20.0, dt: float = 0.01) -> Scenario:
    """Table 2 scenario ``name`` with start positions drawn from ``seed``.

    Each sphere starts at a distance from the end effector drawn uniformly from the scenario's
    range, in a random direction (z kept above the table), and clear of every robot sphere.
    """
    from shared.robot.model import RobotModel

    if name not in TABLE2:
        raise ScenarioError("scenario", f"unknown built-in {name!r}; choose from {', '.join(BUILTIN)}")
    params = TABLE2[name]
    model = RobotModel()
    kin = model.compute(np.asarray(DEFAULT_Q0))
    ee = kin.ee_position
    rng = np.random.default_rng(seed)
    obstacles = []
    for sphere_name, priority, radius in TABLE2_SPHERES:
        for _ in range(10_000):
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            start = ee + rng.uniform(*params["distance"]) * direction
            if start[2] > 0.05 and clear_of_robot(kin, start, radius):
                break
        else:  # pragma: no cover - the ranges make this practically impossible
            raise RuntimeError("could not place an obstacle clear of the robot")
        obstacles.append(
            {
                "name": sphere_name,
                "priority": priority,
                "radius": radius,
                "motion": {"type": "spring_damper", "start": [float(v) for v in start],
                           "k": params["k"], "b": params["b"], "vmax": params["vmax"]},
            }
        )
    raw = {
        "name": name,
        "seed": seed,
        "duration": duration,
        "dt": dt,
        "trajectory": DEFAULT_TRAJECTORY,
        "obstacles": obstacles,
        "safety": copy.deepcopy(TABLE2_SAFETY),
        "robot": {"q0": list(DEFAULT_Q0), "geometry": TABLE2_GEOMETRY},
    }
    return parse_scenario(raw, name)


def load_scenario(spec: str | Path, seed: int = 0) -> Scenario:
    """A built-in name (``easy``/``medium``/``hard``) or a YAML/JSON file path."""
    if str(spec) in TABLE2:
        return builtin_scenario(str(spec), seed)
    path = Path(spec)
    if not path.is_file():
        raise ScenarioError("scenario", f"{spec!r} is neither a built-in ({', '.join(BUILTIN)}) nor a file")
    try:
        raw = parse_document(path.read_text(encoding="utf-8"), str(spec))
    except ConfigSyntaxError as exc:
        raise ScenarioError("", f"cannot parse {exc}") from None
    try:
        scenario = parse_scenario(raw, path.stem)
    except ScenarioError as exc:
        exc.source = str(spec)
        raise
    if scenario.seed is None:
        scenario.seed = seed
    return scenario
