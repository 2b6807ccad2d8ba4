"""Helpers shared by the experiments: scenario variants, robot models, custom obstacle motions."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np

from shared.robot.model import RobotModel, SphereSpec, fr3_link_spheres
from services.scenario import DEFAULT_Q0, Scenario, builtin_scenario, clear_of_robot, parse_scenario

_MODELS: dict[Any, RobotModel] = {}


def fr3_model(link_radii: dict[str, float] | None = None) -> RobotModel:
    """The FR3 with link spheres (default radii unless given); cached per process."""
    key = ("links", tuple(sorted((link_radii or {}).items())) if link_radii else None)
    if key not in _MODELS:
        _MODELS[key] = RobotModel(spheres=fr3_link_spheres(link_radii)) if link_radii else RobotModel()
    return _MODELS[key]


def geometry_model(geometry: str) -> RobotModel:
    """The FR3 with a named barrier geometry (``shared.robot.geometry``); cached per process."""
    key = ("geometry", str(geometry))
    if key not in _MODELS:
        _MODELS[key] = RobotModel(geometry=str(geometry))
    return _MODELS[key]


def fr3_ee_model(radius: float) -> RobotModel:
    """The FR3 with a single sphere at the flange (Table 1: barriers between EE and head/hand)."""
    key = ("ee", float(radius))
    if key not in _MODELS:
        _MODELS[key] = RobotModel(spheres=[SphereSpec("ee", "fr3_flange", (0.0, 0.0, 0.0), float(radius))])
    return _MODELS[key]


def table2_scenario(name: str, seed: int, cfg: dict[str, Any]) -> Scenario:
    """``builtin_scenario(name, seed)`` (Table 2 start positions and Eq. 17 constants) with the
    open choices of the ``table3`` config section applied (duration, dt, task, radii, priorities,
    safety, and ``mirror``: ``{"blue": "red"}`` starts blue opposite red about the end effector,
    so that the two close in from both sides)."""
    base = builtin_scenario(name, seed, duration=float(cfg["duration"]), dt=float(cfg["dt"]))
    raw = base.to_dict()
    mirror = cfg.get("mirror") or {}
    if mirror:
        _mirror_starts(raw, mirror)
    raw["trajectory"] = copy.deepcopy(cfg["trajectory"])
    radii = cfg.get("radii") or {}
    priorities = cfg.get("priorities") or {}
    for o in raw["obstacles"]:
        if o["name"] in radii:
            o["radius"] = float(radii[o["name"]])
        if o["name"] in priorities:
            o["priority"] = int(priorities[o["name"]])
    safety = dict(raw["safety"])
    safety.update(copy.deepcopy(cfg.get("safety") or {}))
    raw["safety"] = safety
    if cfg.get("geometry"):  # the filter's barrier geometry (default: Table 2's paper spheres)
        raw["robot"] = {**raw.get("robot", {}), "geometry": str(cfg["geometry"])}
    if cfg.get("perception"):  # the simulated camera (default: ideal)
        raw["perception"] = copy.deepcopy(cfg["perception"])
    return parse_scenario(raw, name)


def _mirror_starts(raw: dict[str, Any], mirror: dict[str, str]) -> None:
    """Start each sphere ``a`` of ``mirror = {a: b}`` at ``b``'s start reflected through the end
    effector (z kept above the table, pushed outwards until clear of the robot's spheres)."""
    kin = RobotModel().compute(np.asarray(DEFAULT_Q0))
    ee = kin.ee_position
    by_name = {o["name"]: o for o in raw["obstacles"]}
    for name, other in mirror.items():
        if name not in by_name or other not in by_name:
            raise ValueError(f"table3.mirror: {name!r} -> {other!r} must name spheres of {sorted(by_name)}")
        offset = ee - np.asarray(by_name[other]["motion"]["start"], dtype=float)
        radius = float(by_name[name]["radius"])
        for scale in np.arange(1.0, 3.0, 0.05):
            start = ee + scale * offset
            start[2] = max(start[2], 0.06)
            if clear_of_robot(kin, start, radius):
                break
        by_name[name]["motion"]["start"] = [float(v) for v in start]


def with_motions(scenario: Scenario, factory: Callable[[], list]) -> Scenario:
    """Make ``scenario`` use motion models from ``factory`` instead of its config.

    ``ClosedLoop`` builds its motions with ``scenario.make_motions()``; the person model of
    ``hcbf.eval.human`` is not a config-file motion type, so this overrides that method on
    this one instance (hook wanted upstream: a ``motions=`` argument to ``ClosedLoop`` /
    ``run_simulation``).
    """
    scenario.make_motions = factory  # type: ignore[method-assign]
    return scenario


def seed_sequence(*keys: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(k) for k in keys])
