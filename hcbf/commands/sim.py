"""``hcbf sim``: run one scenario in-process and write its metrics as JSON."""

from __future__ import annotations

import argparse
import json
import sys

from shared.jsonio import write_json_atomic


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="run a scenario in-process (no transport) and report metrics",
        description="Run one scenario (the simulated person and the task) in this process, without "
        "Zenoh: controller, safety filter and a kinematic FR3 stepped together. Prints one summary line (tracking "
        "RMSE, minimum distance per obstacle, filter statuses and solve times); --json writes all metrics.",
    )
    p.add_argument("--scenario", default="hard", help="easy | medium | hard | PATH to a YAML/JSON scenario")
    # the services' default mode, so that an in-process run filters like the stack does
    p.add_argument("--method", choices=("hcbf", "cbf", "lexicographic"), default="lexicographic",
                   help="safety filter: lexicographic (one QP per violated level; the services' mode), "
                        "hcbf (the paper's weighted hierarchical CBF) or cbf (the plain CBF)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the scenario (the person's motion)")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="set",
                   help="override a scenario key, e.g. --set duration=5 --set perception.rate_hz=30 "
                        "(repeatable; value parsed as YAML and checked like the file's)")
    p.add_argument("--print-config", action="store_true",
                   help="print the effective scenario (after --set) as YAML and exit")
    p.add_argument("--json", dest="json_out", default=None, help="also write the metrics as JSON to this file")
    p.add_argument("--rerun", dest="rerun_out", default=None, metavar="OUT.rrd",
                   help="also write a rerun recording of the run (the monitor's pictures, hcbf.observe)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hcbf.sim import run_simulation
    from services.scenario import ScenarioError, load_scenario

    if args.duration is not None and args.duration <= 0:
        print("hcbf sim: --duration must be > 0", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario, seed=args.seed, overrides=args.set)
    except ScenarioError as exc:
        print(f"hcbf sim: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        from shared.config import dump_config

        print(dump_config(scenario.to_dict()), end="")
        return 0
    if args.rerun_out:
        from hcbf.observe.sim import SimRerunRecorder
        from shared.robot.geometry import load_collision_model
        from shared.robot.model import RobotModel

        model = RobotModel(geometry=load_collision_model(scenario.geometry, scenario.tool))
        eps = scenario.filter_config().epsilon
        with SimRerunRecorder(args.rerun_out, model=model, mode=args.method, epsilon=eps) as recorder:
            result = run_simulation(
                scenario, args.method, seed=args.seed, duration=args.duration, on_step=recorder, model=model
            ).to_dict()
        print(f"hcbf sim: rerun recording of {recorder.steps} steps written to {args.rerun_out}")
    else:
        result = run_simulation(scenario, args.method, seed=args.seed, duration=args.duration).to_dict()
    if args.json_out:
        write_json_atomic(args.json_out, result)
    summary = ", ".join(
        f"{o['name']} d_min {o['d_min']:.3f}{' VIOLATED' if o['violated'] else ''}" for o in result["obstacles"]
    )
    print(
        f"{result['scenario']} / {result['method']} / seed {result['seed']}: rmse {result['rmse']:.4f} m; "
        f"{summary or 'no obstacles'}; status {json.dumps(result['status_counts'])}; "
        f"filter median {result['solve_us']['median']:.0f} us p99 {result['solve_us']['p99']:.0f} us"
    )
    return 0
