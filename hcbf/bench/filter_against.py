"""``hcbf bench filter --against CHECKOUT``: this checkout's safety step against another's, in one process.

On a machine whose speed drifts (a shared VM: 2x within minutes was seen), two whole bench runs
one after the other compare the minutes more than the code. Here both versions are loaded into
this process and timed on the same states, alternately, state by state (the order swapped every
state and round), and each state keeps its fastest of ``rounds`` calls per version: a slow
moment then costs both versions the same, and what remains is the code's difference.

How the other version is loaded (:func:`load_other`): this process's ``hcbf``, ``services`` and
``shared`` modules are set aside, the other checkout's are imported from its path (its own numba
kernels compile or load from its own cache), its steps and states are built while they are the
imported ones (so its in-function imports find its own modules), and then this checkout's
modules are put back. The other version's objects keep their own modules' globals. The other
checkout must have ``hcbf.bench.filter`` with ``select`` and ``build``, as this one. Each version
builds its states with its own bench from the same seed: the same states while the bench's
generator is unchanged (``differing_states`` shows it when not).

Output per case: each version's ``median_us`` / ``p99_us`` / ``max_us`` and per stage (the stage
this checkout's step ended in), ``ratio`` (this / other: median, p99, and the fallback states'
total), and ``differing_states``: states whose stage, status or point (beyond 1e-9 rad/s) differ
between the versions (0 when the change is meant to keep every answer). ``not_in_other`` lists
this checkout's cases the other does not have (a case added since): they are left out.
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

#: The top-level packages of a checkout (what is swapped).
PACKAGES = ("hcbf", "services", "shared")
_FAST = ("fast", "primary")


class AgainstError(ValueError):
    """The other checkout cannot be loaded (not a checkout, or without the bench's API)."""


def _ours(name: str) -> bool:
    return name.split(".", 1)[0] in PACKAGES


@contextmanager
def _modules_of(path: Path):
    """While inside: ``import hcbf...`` / ``services...`` / ``shared...`` load from ``path``."""
    saved = {name: mod for name, mod in sys.modules.items() if _ours(name)}
    for name in saved:
        del sys.modules[name]
    sys.path.insert(0, str(path))
    importlib.invalidate_caches()
    try:
        yield
    finally:
        sys.path.remove(str(path))
        for name in [n for n in sys.modules if _ours(n)]:
            del sys.modules[name]
        sys.modules.update(saved)
        importlib.invalidate_caches()


def load_other(path: str | os.PathLike, cases: list[str] | None, samples: int, seed: int) -> list[tuple]:
    """The other checkout's ``(label, step, states)`` per case, built and warmed up with its
    own modules (see the module doc)."""
    root = Path(path).resolve()
    if not (root / "hcbf" / "bench" / "filter.py").is_file():
        raise AgainstError(f"--against {path}: not a checkout of this project (no hcbf/bench/filter.py)")
    with _modules_of(root):
        try:
            bench = importlib.import_module("hcbf.bench.filter")
        except Exception as exc:  # noqa: BLE001 - any import failure of the other version
            raise AgainstError(f"--against {path}: its hcbf.bench.filter does not import: {exc}") from exc
        if not Path(bench.__file__).resolve().is_relative_to(root):
            raise AgainstError(f"--against {path}: imported {bench.__file__} instead")
        if not all(hasattr(bench, name) for name in ("select", "build")):
            raise AgainstError(f"--against {path}: its hcbf.bench.filter has no select/build")
        built = []
        for case in bench.select(cases):
            step, states = bench.build(case, samples, seed)
            step.filter.warm_up()
            built.append((case.label, step, states))
    return built


def _stats(times: np.ndarray) -> dict:
    return {"median_us": float(np.median(times)), "p99_us": float(np.percentile(times, 99)),
            "max_us": float(times.max())}


def compare(path: str | os.PathLike, samples: int = 2000, seed: int = 0, cases: list[str] | None = None,
            rounds: int = 3) -> dict:
    """Time this checkout's cases against ``path``'s (module doc); the JSON of the comparison."""
    from hcbf.bench.filter import build, select
    from hcbf.bench.machine import machine_info

    if rounds < 1:
        raise ValueError("rounds must be >= 1")
    others = {label: (other, states) for label, other, states in load_other(path, cases, samples, seed)}
    out = []
    missing = []  # this checkout's cases the other does not have (a case added since)
    for case in select(cases):
        if case.label not in others:
            missing.append(case.label)
            continue
        other, other_states = others[case.label]
        step, states = build(case, samples, seed)
        step.filter.warm_up()
        versions = ((step, states), (other, other_states))
        best = np.full((2, len(states)), np.inf)
        stage = [""] * len(states)
        differing = 0
        for r in range(rounds):
            for i in range(len(states)):
                results = [None, None]
                for v in ((0, 1) if (i + r) % 2 == 0 else (1, 0)):
                    s, st = versions[v]
                    t0 = time.perf_counter_ns()
                    results[v] = s(*st[i])
                    dt = time.perf_counter_ns() - t0
                    if dt < best[v, i]:
                        best[v, i] = dt
                if r == 0:
                    a, b = results
                    stage[i] = a.stage
                    differing += int((a.stage, a.status) != (b.stage, b.status)
                                     or not np.allclose(a.qdot, b.qdot, rtol=0.0, atol=1e-9))
        best /= 1e3
        fallback = np.array([s not in _FAST for s in stage])
        by_stage = {s: np.array([x == s for x in stage]) for s in sorted(set(stage))}
        entry = {"name": case.label, "samples": len(states), "differing_states": differing}
        for v, key in ((0, "this"), (1, "other")):
            entry[key] = {**_stats(best[v]),
                          "stage_us": {s: _stats(best[v][sel]) for s, sel in by_stage.items()}}
        entry["ratio"] = {
            "median": entry["this"]["median_us"] / entry["other"]["median_us"],
            "p99": entry["this"]["p99_us"] / entry["other"]["p99_us"],
            "fallback_total": float(best[0][fallback].sum() / best[1][fallback].sum()) if fallback.any() else None,
        }
        out.append(entry)
    return {"machine": machine_info(), "against": str(Path(path).resolve()), "rounds": rounds,
            "timing": "each state's fastest of `rounds` calls per version, alternating state by state",
            "cases": out, "not_in_other": missing}
