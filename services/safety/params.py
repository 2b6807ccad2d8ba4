"""The one builder of the safety filter's parameters (service, simulation and experiments).

A safety section has the same keys wherever it is written (the safety service's ``filter``
section, a scenario's ``safety``, an experiment's config)::

    mode: hcbf | cbf | lexicographic
    gamma: 1.0                  # a number for every level, or {level: gamma}
    gamma_levels: {0: 2.0}      # per-level overrides of a number ``gamma``
    beta: {1: 500, 2: 250}      # relaxation weights, levels >= 1
    beta_default: 100           # levels not in beta
    delta_max: {2: 0.6}         # relaxation caps (Fig. 11)
    performance_weight: 200
    epsilon: 0.02               # margin of Eq. 11 (m)
    environment_gamma: 1.0      # static obstacles
    acceleration_aware: {0: true}   # braking-distance barrier per level (default: level 0 only)
    braking_fraction: 0.5       # share of a row's deceleration capability it may assume
    lexicographic_ratio / lexicographic_tolerance   # lexicographic mode (filter docstring)
    max_iter / max_iter_in / ...   # the solver fields of FilterConfig

Defaults are ``FilterConfig``'s (docs/config.md; epsilon 0.02 m for the services, ``hcbf up``
and new scenarios), except ``mode``: the services' ``DEFAULT_MODE``. The paper's experiments
state their own values (``PAPER_SAFETY``: Section 4.1, epsilon 0, velocity-level barrier) in
the scenario, so nothing but the section decides.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from services.safety.filter import DEFAULT_MODE, FilterConfig
from shared.config_errors import SectionError

#: Section 4.1 of the paper (Table 3 / Table 1 / Fig. 10): gamma 1.0 for every level, beta blue
#: 500 / green 250, performance weight 200, no margin.
PAPER_SAFETY: dict[str, Any] = {
    "gamma": 1.0,
    "beta": {1: 500.0, 2: 250.0},
    "performance_weight": 200.0,
    "delta_max": {},
    "epsilon": 0.0,
    # the paper's barrier is velocity-level (the acceleration-aware one is ours, wave 2)
    "acceleration_aware": {},
}

_FIELDS = {f.name for f in dataclasses.fields(FilterConfig)}
_LEVEL_MAPS = ("beta", "delta_max", "gamma_levels")


def _levels(name: str, raw: Any) -> dict[int, float]:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise ValueError(f"{name}: must be a mapping {{level: number}}, got {raw!r}")
    out = {}
    for key, value in raw.items():
        try:
            # Levels may arrive as YAML/JSON strings ("1"); "1.5" or true are not levels.
            if isinstance(key, bool) or isinstance(value, bool) or (isinstance(key, float) and not key.is_integer()):
                raise TypeError
            level = int(key)
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: level {key!r} -> {value!r} must be integer -> number") from None
        out[level] = number
    return out


def _flags(name: str, raw: Any) -> dict[int, bool]:
    """``{level: true|false}`` (YAML keys may be strings)."""
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise ValueError(f"{name}: must be a mapping {{level: true|false}}, got {raw!r}")
    out = {}
    for key, value in raw.items():
        try:
            level = int(key)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: level {key!r} must be an integer") from None
        if not isinstance(value, bool):
            raise ValueError(f"{name}[{key}] must be true or false, got {value!r}")
        out[level] = value
    return out


def filter_config(section: Mapping[str, Any] | None, mode: str | None = None, where: str = "safety") -> FilterConfig:
    """Validated ``FilterConfig`` from a safety section; ``mode`` overrides the section's.

    Unknown keys are rejected (a typo must not silently fall back to a default). Errors are
    ``ValueError``s naming ``where``; those about the section as a whole (unknown keys, a value
    ``FilterConfig`` rejects) are :class:`SectionError`s."""
    s = dict(section or {})
    allowed = (_FIELDS - {"gamma", "gamma_default"}) | {"gamma", "gamma_levels"}
    unknown = sorted(set(map(str, s)) - allowed)
    if unknown:
        raise SectionError(where, f"unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    kwargs: dict[str, Any] = {}
    gamma = s.pop("gamma", None)
    if isinstance(gamma, Mapping):
        kwargs["gamma"] = _levels(f"{where}.gamma", gamma)
    elif gamma is not None:
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)):
            raise ValueError(f"{where}.gamma: must be a number or {{level: gamma}}, got {gamma!r}")
        kwargs["gamma_default"] = float(gamma)
    if "gamma_levels" in s:
        kwargs.setdefault("gamma", {}).update(_levels(f"{where}.gamma_levels", s.pop("gamma_levels")))
    for key in ("beta", "delta_max"):
        if key in s:
            kwargs[key] = _levels(f"{where}.{key}", s.pop(key))
    if "acceleration_aware" in s:
        kwargs["acceleration_aware"] = _flags(f"{where}.acceleration_aware", s.pop("acceleration_aware"))
    kwargs.update(s)
    if mode is not None:
        kwargs["mode"] = mode
    kwargs.setdefault("mode", DEFAULT_MODE)  # the services' mode, unless the section names one
    try:
        cfg = FilterConfig(**kwargs)
        cfg.validate()
    except (TypeError, ValueError) as exc:
        raise SectionError(where, str(exc)) from None
    return cfg
