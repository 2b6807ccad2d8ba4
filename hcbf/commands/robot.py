"""``hcbf robot geometry|coverage|recover``: the robot's barrier geometry and the operator's recover.

::

    hcbf robot geometry [--preset P] [--tool FILE] --q q1,...,q7 [--json OUT]
    hcbf robot coverage [--preset P] [--samples 200] [--points-per-config 2000] [--seed 0] [--json OUT]

``geometry`` prints (or writes) the primitives in the base frame at ``q``; ``coverage`` samples
configurations and points on Franka's coarse collision model of the FR3 + hand and reports how
much of it lies outside the barrier geometry (target: nothing, max gap <= 0). ``recover``
(``hcbf.commands.robot_recover``) clears a latched bridge fault.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_PRESET = "fr3_hand"  # = shared.robot.geometry.DEFAULT_GEOMETRY (kept light to import)


def _q(text: str) -> list[float]:
    try:
        q = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--q must be 7 comma-separated numbers, got {text!r}") from None
    if len(q) != 7:
        raise argparse.ArgumentTypeError(f"--q must be 7 comma-separated numbers, got {len(q)}")
    return q


def _model(args):
    import yaml

    from shared.robot.geometry import load_collision_model

    tool = None
    if getattr(args, "tool", None):
        tool = yaml.safe_load(Path(args.tool).read_text())
        if isinstance(tool, dict):
            tool = tool.get("tool", tool.get("primitives"))
    return load_collision_model(args.preset, tool)


def _emit(doc: dict, out: str | None) -> None:
    from shared.jsonio import json_safe

    text = json.dumps(json_safe(doc), indent=2) + "\n"
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
    else:
        sys.stdout.write(text)


def _geometry(args) -> int:
    import numpy as np

    from shared.robot.geometry import GeometryError
    from shared.robot.model import RobotModel

    try:
        model = RobotModel(geometry=_model(args))
    except (GeometryError, OSError) as exc:
        print(f"hcbf robot geometry: {exc}", file=sys.stderr)
        return 2
    q = np.asarray(args.q, dtype=float)
    if np.any(q < model.q_min) or np.any(q > model.q_max):
        print("hcbf robot geometry: --q is outside the FR3 joint limits", file=sys.stderr)
        return 2
    g = model.compute(q).geometry
    _emit({"preset": args.preset, "q": q.tolist(), "primitives": g.to_json()}, args.json)
    return 0


def _coverage(args) -> int:
    from shared.robot.coverage import coverage
    from shared.robot.geometry import GeometryError

    try:
        model = _model(args)
    except (GeometryError, OSError) as exc:
        print(f"hcbf robot coverage: {exc}", file=sys.stderr)
        return 2
    report = coverage(model, args.samples, args.points_per_config, args.seed)
    report["preset"] = args.preset
    _emit(report, args.json)
    if not args.json:
        return 0
    print(f"{args.preset}: uncovered {report['uncovered_fraction']:.4f}, max gap {report['max_gap_m'] * 1000:.1f} mm "
          f"({report['points']} points, {args.samples} configurations)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("robot", help="barrier geometry (geometry, coverage) and operator recovery (recover)",
                       description="The barrier geometry of the robot (geometry, coverage) and the operator's "
                       "recovery from a latched bridge fault (recover).")
    rsub = p.add_subparsers(dest="robot_command", metavar="ACTION")
    rsub.required = True
    g = rsub.add_parser("geometry", help="the primitives in the base frame at q (JSON)")
    g.add_argument("--preset", default=DEFAULT_PRESET, help="preset (paper, fr3_hand, fr3_flange) or YAML file")
    g.add_argument("--tool", default=None, help="YAML list of tool primitives (flange frame) to add")
    g.add_argument("--q", type=_q, required=True, help="joint angles q1,...,q7 (rad)")
    g.add_argument("--json", default=None, help="write here instead of stdout")
    g.set_defaults(func=_geometry)
    c = rsub.add_parser("coverage", help="how much of Franka's coarse FR3+hand model lies outside")
    c.add_argument("--preset", default=DEFAULT_PRESET, help="preset (paper, fr3_hand, fr3_flange) or YAML file")
    c.add_argument("--tool", default=None, help="YAML list of tool primitives (flange frame) to add")
    c.add_argument("--samples", type=int, default=200, help="random configurations")
    c.add_argument("--points-per-config", type=int, default=2000, help="reference surface points per configuration")
    c.add_argument("--seed", type=int, default=0, help="random seed")
    c.add_argument("--json", default=None, help="write the report here instead of stdout")
    c.set_defaults(func=_coverage)
    from hcbf.commands.robot_recover import add_recover

    add_recover(rsub)
