"""``hcbf eval table3|table1|fig10|fig11|coverage|timeseries|scenarios|fidelity|fast_hand|all``.

The paper's experiments, plus issue 12's (every filter mode: ``cbf``, ``hcbf``, ``lexicographic``).

Each experiment prints a progress bar, then writes JSON + CSV + Markdown + PNG into ``--out``
(each file atomically: an interrupted run never leaves a half-written file). ``all`` runs every
experiment with the defaults and writes ``DIR/results.md`` (our numbers beside the paper's),
the figures into ``DIR/figures/`` and the data files into ``DIR/data/`` (or ``--data-dir``).
Runs are deterministic given the seeds and spread over ``--jobs`` spawned processes. Every
open parameter is in ``hcbf/eval/config.py``; ``--config FILE.yaml`` overrides any of them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="reproduce the paper's tables and figures (in-process simulation)")
    esub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    esub.required = True

    def common(q: argparse.ArgumentParser, out_default: str = "eval-results") -> None:
        q.add_argument("--out", default=out_default, help=f"output directory (default: {out_default})")
        q.add_argument("--jobs", type=_positive_int, default=None, help="worker processes (default: config, 2)")
        q.add_argument("--config", default=None, help="YAML/JSON file overriding hcbf/eval/config.py defaults")
        q.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="set",
                       help="override one config key after --config, e.g. --set table3.dt=0.005 "
                            "(repeatable; value parsed as YAML; sections merge as in the file)")
        q.add_argument("--print-config", action="store_true",
                       help="print the effective config (defaults, --config, options, --set) as YAML and exit")
        q.set_defaults(func=run)

    q = esub.add_parser("table3", help="Table 3: plain vs hierarchical CBF, Easy/Medium/Hard")
    q.add_argument("--seeds", type=_positive_int, default=None, help="seeds per scenario (default: 10)")
    q.add_argument("--duration", type=_positive_float, default=None, help="seconds per run (default: 20)")
    common(q)
    for name, helptext in (("table1", "Table 1: four trajectories with a simulated person"),
                           ("fig10", "Fig. 10: v_rel vs distance scatter and convex hulls")):
        q = esub.add_parser(name, help=helptext)
        q.add_argument("--runs", type=_positive_int, default=None, help="runs per trajectory (default: 10)")
        q.add_argument("--duration", type=_positive_float, default=None, help="seconds per run (default: 30)")
        common(q)
    q = esub.add_parser("fig11", help="Fig. 11: 2-DOF planar arm, two prioritised obstacles")
    q.add_argument("--duration", type=_positive_float, default=None, help="seconds per panel run (default: 8)")
    common(q)
    q = esub.add_parser("coverage", help="Fig. 3: numerical coverage test of QP feasibility")
    q.add_argument("--samples", type=_positive_int, default=None, help="obstacle configurations per set (default: 2000)")
    common(q)
    q = esub.add_parser("scenarios", help="issue 12: head sweep, leaning person, squeeze; every method, two set-ups")
    q.add_argument("--seeds", dest="scenario_seeds", type=_positive_int, default=None, help="runs per cell (default: 5)")
    common(q)
    q = esub.add_parser("fidelity", help="issue 12: gamma sweep, equal radii, two priority-0 spheres with caps")
    q.add_argument("--seeds", dest="fidelity_seeds", type=_positive_int, default=None,
                   help="seeds per scenario (default: 10)")
    common(q)
    q = esub.add_parser("fast_hand", help="a fast hand: old margin rule vs reaction-time margin")
    common(q)
    q = esub.add_parser("timeseries", help="Figs. 7-9: distances, joint velocities and positions of one run")
    q.add_argument("--duration", type=_positive_float, default=None, help="seconds (default: 40)")
    common(q)
    q = esub.add_parser("geometry", help="paper spheres vs fr3_hand capsules against the real robot; fast hand margins")
    q.add_argument("--seeds", type=_positive_int, default=None, help="seeds per Table 3 scenario (default: 10)")
    common(q)
    q = esub.add_parser("report", help="results.md again from the data of an earlier 'all' (no runs)")
    q.add_argument("--data-dir", default=None, help="the data of 'all' (default: OUT/data)")
    common(q)
    q = esub.add_parser("all", help="every experiment with its defaults, plus results.md")
    q.add_argument("--seeds", type=_positive_int, default=None, help="Table 3 seeds per scenario (default: 10)")
    q.add_argument("--data-dir", default=None, help="where the JSON/CSV/Markdown tables go (default: OUT/data)")
    common(q)


def _config(args: argparse.Namespace) -> dict:
    from hcbf.eval.config import load_config

    over: dict = {}
    exp = args.experiment
    seeds = getattr(args, "seeds", None)
    if seeds is not None and exp == "geometry":
        over.setdefault("geometry", {})["seeds"] = seeds
    elif seeds is not None:
        over.setdefault("table3", {})["seeds"] = seeds
    duration = getattr(args, "duration", None)
    runs = getattr(args, "runs", None)
    if exp == "table3" and duration is not None:
        over.setdefault("table3", {})["duration"] = duration
    if exp in ("table1", "fig10"):
        if duration is not None:
            over.setdefault("table1", {})["duration"] = duration
        if runs is not None:
            over.setdefault("table1", {})["runs"] = runs
            over.setdefault("fig10", {})["runs_per_trajectory"] = runs
    if exp == "fig11" and duration is not None:
        over.setdefault("fig11", {})["duration"] = duration
    if exp == "timeseries" and duration is not None:
        over.setdefault("timeseries", {})["duration"] = duration
    if getattr(args, "scenario_seeds", None) is not None:
        over.setdefault("scenarios", {})["seeds"] = args.scenario_seeds
    if getattr(args, "fidelity_seeds", None) is not None:
        over.setdefault("fidelity", {})["seeds"] = args.fidelity_seeds
    if exp == "coverage" and getattr(args, "samples", None) is not None:
        over.setdefault("coverage", {})["samples"] = args.samples
    if args.jobs is not None:
        over["jobs"] = args.jobs
    return load_config(args.config, over, getattr(args, "set", ()))


def run(args: argparse.Namespace) -> int:
    from shared.cli_support import require_extra

    if args.print_config:
        from shared.config import dump_config

        try:
            print(dump_config(_config(args)), end="")
        except (OSError, ValueError) as exc:
            print(f"hcbf eval: {exc}", file=sys.stderr)
            return 2
        return 0
    require_extra("eval", "matplotlib")  # before minutes of runs, not at the first figure
    try:
        cfg = _config(args)
    except (OSError, ValueError) as exc:
        print(f"hcbf eval: {exc}", file=sys.stderr)
        return 2
    from hcbf.eval import suite

    out = Path(args.out)
    t0 = time.monotonic()
    try:
        if args.experiment == "all":
            data_dir = Path(args.data_dir) if args.data_dir else out / "data"
            written = suite.run_all(cfg, out, data_dir)
        elif args.experiment == "report":
            written = suite.render_from_data(cfg, out, Path(args.data_dir) if args.data_dir else out / "data")
        else:
            written = suite.run_experiment(args.experiment, cfg, out)
    except KeyboardInterrupt:
        print("\nhcbf eval: interrupted; no partial files were written", file=sys.stderr)
        return 130
    for path in written:
        print(f"wrote {path}")
    print(f"hcbf eval {args.experiment}: done in {time.monotonic() - t0:.1f} s")
    return 0
