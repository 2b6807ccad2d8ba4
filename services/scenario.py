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

The schema is ``ScenarioFile`` (dataclasses, ranges beside the fields), loaded by the services'
loader (``shared.config``): unknown keys are errors at every level (top level, ``obstacles[i]``
and their ``motion``, ``trajectory``, ``robot``, ``controller``, ``environment`` entries,
``perception``; ``safety`` by ``services.safety.params``), naming the file and line, the key path
and the closest known key (``demo.yaml:2: unknown key 'duraton' (did you mean 'duration'?)``), and
so are values of the wrong type or out of range
(``demo.yaml:8: invalid value for 'obstacles[1].radius': must be >= 0 m, got -0.05``).

``easy``, ``medium`` and ``hard`` are built in: the paper's Table 2, three spheres red/blue/green at priorities 0/1/2 chasing the end effector with
the spring-damper of Eq. 17, started at a random distance (from the seed) clear of the robot.
Everything is validated before a run; errors name the offending field.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from services.controller.trajectories import trajectory_from_config
from services.safety.environment import Environment
from shared.config import ConfigError, load_config
from shared.config_errors import ConfigSyntaxError, SectionError, UnknownKeyError, parse_marked
from shared.config_fields import bounded
from shared.motion import motion_from_config
from shared.robot.geometry import load_collision_model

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
BUILTIN = tuple(TABLE2)


class ScenarioError(ValueError):
    """A scenario is malformed; ``field`` names the offending entry, ``source`` where it came from
    (``scenario.yaml:12``; the file alone if the line is unknown, ``None`` for a mapping)."""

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
    perception: dict[str, Any] = field(default_factory=lambda: dataclasses.asdict(PerceptionSection()))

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
        except SectionError as exc:  # this error names the section itself
            raise ScenarioError("safety", exc.message) from None
        except ValueError as exc:
            raise ScenarioError("safety", str(exc)) from None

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


# ---- the schema: what a scenario file may say (checked by shared.config's loader) ------------
# Sections whose keys depend on a ``type`` (an obstacle's ``motion``, ``trajectory``,
# ``environment`` entries) and ``safety`` are mappings checked by their own strict builders in
# ``ScenarioFile.validate`` (shared.motion, services.controller.trajectories,
# services.safety.environment, services.safety.params).


@dataclass
class ObstacleSection:
    radius: float = bounded(ge=0.0, unit="m")
    motion: dict[str, Any]  # {type: static | linear | waypoints | spring_damper, ...}: shared.motion
    name: str | None = None  # default: obstacle<i>
    priority: int = bounded(0, ge=0, le=15)


@dataclass
class RobotSection:
    q0: list[float] = field(default_factory=lambda: list(DEFAULT_Q0))
    #: Barrier geometry (docs/geometry.md): a preset or a collision-model file, and tool primitives.
    geometry: str = SCENARIO_GEOMETRY
    tool: list | None = None

    def validate(self) -> None:
        if len(self.q0) != 7 or not np.all(np.isfinite(self.q0)):
            raise ConfigError("q0", f"must be 7 finite joint angles, got {self.q0}")


@dataclass
class ControllerSection:
    """``services.controller.ik.PerformanceControllerConfig``'s keys; unset = its default."""

    gain: float | None = None
    damping: float | None = None
    null_space_gain: float | list[float] | None = None


@dataclass
class PerceptionSection:
    """The simulated perception chain of ``hcbf.sim`` (defaults: ideal)."""

    rate_hz: float = bounded(0.0, ge=0.0, unit="Hz", note="(0 = every step)")
    latency_s: float = bounded(0.0, ge=0.0, unit="s")
    noise_m: float = bounded(0.0, ge=0.0, unit="m")
    #: reaction = wave 2's separation, legacy = the old step at 0.1 s, none.
    margin: Literal["reaction", "legacy", "none"] = "reaction"


@dataclass
class ScenarioFile:
    """A scenario as written (YAML/JSON or a mapping); :func:`parse_scenario` builds a Scenario."""

    name: str | None = None
    seed: int | None = None
    duration: float = bounded(20.0, gt=0.0, unit="s")
    dt: float = bounded(0.01, gt=0.0, unit="s")
    trajectory: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_TRAJECTORY))
    obstacles: list[ObstacleSection] = field(default_factory=list)
    safety: dict[str, Any] | None = None
    robot: RobotSection = field(default_factory=RobotSection)
    controller: ControllerSection = field(default_factory=ControllerSection)
    environment: list | None = None
    perception: PerceptionSection = field(default_factory=PerceptionSection)

    def validate(self) -> None:
        if self.dt > self.duration:
            raise ConfigError("dt", f"must be <= duration ({self.duration})")
        _checked("trajectory", trajectory_from_config, self.trajectory)
        for i, o in enumerate(self.obstacles):
            where = f"obstacles[{i}].motion"
            _checked(where, motion_from_config, o.motion, where)
        names = [o.name or f"obstacle{i}" for i, o in enumerate(self.obstacles)]
        if len(set(names)) != len(names):
            raise ConfigError("obstacles", f"names must be unique, got {names}")
        _checked("robot.geometry", load_collision_model, self.robot.geometry, self.robot.tool or [])
        _checked("environment", Environment.from_config, self.environment or [], "environment")
        # Imported here: importing this module must not load the filter and its QP solver.
        from services.safety.params import filter_config

        try:
            filter_config(self.safety, where="safety")
        except SectionError as exc:  # ConfigError names the section itself
            raise ConfigError("safety", exc.message) from None
        except ValueError as exc:
            raise ConfigError("safety", str(exc)) from None


def _checked(where: str, build: Any, *args: Any) -> None:
    """Run a section's own builder; its error as a ConfigError (an unknown key keeps its full path)."""
    try:
        build(*args)
    except UnknownKeyError as exc:
        raise ConfigError(exc.path, exc.message) from None
    except ValueError as exc:
        raise ConfigError(where, str(exc)) from None


def _to_scenario(f: ScenarioFile, name: str) -> Scenario:
    return Scenario(
        name=f.name if f.name is not None else name,
        duration=f.duration,
        dt=f.dt,
        trajectory=f.trajectory,
        obstacles=[ObstacleSpec(o.name or f"obstacle{i}", o.priority, o.radius, o.motion)
                   for i, o in enumerate(f.obstacles)],
        safety=f.safety or {},
        q0=np.asarray(f.robot.q0, dtype=float),
        controller={k: v for k, v in dataclasses.asdict(f.controller).items() if v is not None},
        seed=f.seed,
        geometry=f.robot.geometry,
        tool=list(f.robot.tool or []),
        environment=list(f.environment or []),
        perception=dataclasses.asdict(f.perception),
    )


def parse_scenario(
    raw: Any,
    name: str = "scenario",
    *,
    source: str = "",
    lines: Mapping[str, int] | None = None,
    overrides: Sequence[str] = (),
) -> Scenario:
    """Validate a scenario mapping and build a ``Scenario``.

    ``source`` / ``lines`` say where ``raw`` came from (a file and the line of each key, for the
    errors); ``overrides`` are ``--set key=value`` items applied on top (``hcbf sim --set``).
    """
    if not isinstance(raw, Mapping):
        raise ScenarioError("<root>", "a scenario must be a mapping", source or None)
    try:
        parsed = load_config(ScenarioFile, overrides=overrides, env_prefix="", data=copy.deepcopy(dict(raw)),
                             data_name=source, data_lines=lines, noun="key")
    except ConfigError as exc:
        raise ScenarioError(exc.field, exc.message, exc.where or None) from None
    return _to_scenario(parsed, name)
#: Smallest surface gap (m) between a Table 2 sphere's start and every robot sphere.
START_CLEARANCE = 0.02


def clear_of_robot(kin, start: np.ndarray, radius: float) -> bool:
    """Whether a sphere at ``start`` is at least ``START_CLEARANCE`` from every robot sphere of
    ``kin`` (the Table 2 starts and their variants, ``hcbf.eval.common``)."""
    gap = np.linalg.norm(kin.sphere_positions - start, axis=1) - kin.sphere_radii - radius
    return bool(gap.min() > START_CLEARANCE)


def builtin_scenario(
    name: str, seed: int, duration: float = 20.0, dt: float = 0.01, overrides: Sequence[str] = ()
) -> Scenario:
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
    return parse_scenario(raw, name, overrides=overrides)


def load_scenario(spec: str | Path, seed: int = 0, overrides: Sequence[str] = ()) -> Scenario:
    """A built-in name (``easy``/``medium``/``hard``) or a YAML/JSON file path; ``overrides``
    are ``--set key=value`` items applied on top (e.g. ``duration=5``, ``perception.rate_hz=30``)."""
    if str(spec) in TABLE2:
        return builtin_scenario(str(spec), seed, overrides=overrides)
    path = Path(spec)
    if not path.is_file():
        raise ScenarioError("scenario", f"{spec!r} is neither a built-in ({', '.join(BUILTIN)}) nor a file")
    try:
        raw, lines = parse_marked(path.read_text(encoding="utf-8"), str(spec))
    except ConfigSyntaxError as exc:
        raise ScenarioError("", f"cannot parse {exc}") from None
    if raw is None:
        raw = {}
    scenario = parse_scenario(raw, path.stem, source=str(spec), lines=lines, overrides=overrides)
    if scenario.seed is None:
        scenario.seed = seed
    return scenario
