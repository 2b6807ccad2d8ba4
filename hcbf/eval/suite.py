"""Running experiments and writing their outputs (used by ``hcbf eval``)."""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path
from typing import Any

from hcbf.eval.output import Bundle

EXPERIMENTS = ("table3", "table1", "fig10", "fig11", "coverage", "timeseries", "scenarios", "fidelity", "fast_hand",
               "geometry")


def _module(name: str):
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose from {', '.join(EXPERIMENTS)}")
    return importlib.import_module(f"hcbf.eval.{name}")


def compute(name: str, cfg: dict[str, Any], cache: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run experiment ``name``; ``cache`` shares the Table 1 person runs with Fig. 10."""
    mod = _module(name)
    print(f"== {name}", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    if name in ("table1", "fig10"):
        result = mod.run(cfg, cache=cache)
    else:
        result = mod.run(cfg)
    elapsed = time.monotonic() - t0
    print(f"== {name}: {elapsed:.1f} s", file=sys.stderr, flush=True)
    return {"result": result, "elapsed_s": elapsed}


def run_experiment(name: str, cfg: dict[str, Any], out: Path) -> list[Path]:
    done = compute(name, cfg)
    bundle: Bundle = _module(name).bundle(done["result"])
    return bundle.commit(out)


def run_all(cfg: dict[str, Any], out: Path, data_dir: Path) -> list[Path]:
    """Every experiment, then ``out/results.md``; figures in ``out/figures``, data in ``data_dir``."""
    from hcbf.eval import report

    from hcbf.eval import table3
    from hcbf.eval.config import deep_merge

    cache: dict[str, Any] = {}
    results: dict[str, Any] = {}
    timings: dict[str, float] = {}
    n_default = int(cfg["table3"]["seeds"])
    n_stats = int((cfg.get("report") or {}).get("table3_seeds") or 0)
    for name in EXPERIMENTS:
        if name == "table3" and n_stats > n_default:
            # One run over the larger seed set; the default-size table is its first seeds.
            done = compute(name, deep_merge(cfg, {"table3": {"seeds": n_stats}}), cache)
            results["table3_stats"] = done["result"]
            results[name] = table3.subset(done["result"], n_default)
        else:
            done = compute(name, cfg, cache)
            results[name] = done["result"]
        timings[name] = done["elapsed_s"]
    # Render everything before writing anything.
    total = Bundle()
    for name in EXPERIMENTS:
        total.merge(_module(name).bundle(results[name]))
    if "table3_stats" in results:
        total.merge(table3.bundle(results["table3_stats"], name=f"table3_{n_stats}seeds"))
    total.json["timings.json"] = timings
    fig_dir = out / "figures"
    text = report.results_markdown(results, cfg, timings, fig_dir, out)
    written = total.commit(data_dir, figure_dir=fig_dir)
    written += Bundle(text={"results.md": text}).commit(out)
    return written


def render_from_data(cfg: dict[str, Any], out: Path, data_dir: Path) -> list[Path]:
    """``out/results.md`` again from the JSON data ``run_all`` wrote (no run): for a change of
    the report's text, or of a default it names, without recomputing every experiment."""
    import json

    from hcbf.eval import report

    results: dict[str, Any] = {}
    for name in EXPERIMENTS:
        results[name] = json.loads((data_dir / f"{name}.json").read_text())
    n_stats = int((cfg.get("report") or {}).get("table3_seeds") or 0)
    stats = data_dir / f"table3_{n_stats}seeds.json"
    if n_stats > int(cfg["table3"]["seeds"]) and stats.exists():
        results["table3_stats"] = json.loads(stats.read_text())
    timings = json.loads((data_dir / "timings.json").read_text())
    text = report.results_markdown(results, cfg, timings, out / "figures", out)
    return Bundle(text={"results.md": text}).commit(out)
