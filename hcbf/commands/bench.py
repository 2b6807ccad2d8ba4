"""``hcbf bench filter|pipeline|perception|bridge``: benchmarks that print (and optionally write) JSON."""

from __future__ import annotations

import argparse
import json

from shared.jsonio import write_json_atomic


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (JSON output)")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH")
    bsub.required = True
    f = bsub.add_parser("filter", help="time the whole safety step over random states")
    f.add_argument("--samples", type=int, default=2000, help="random states timed per case")
    f.add_argument("--seed", type=int, default=0, help="random seed of the states")
    f.add_argument("--case", action="append", default=None, help="only this case (repeatable; default: all)")
    f.add_argument("--json", dest="json_out", default=None, help="also write the JSON to this file")
    f.add_argument("--against", metavar="CHECKOUT", default=None,
                   help="time against another checkout of this project in the same process, state by state "
                        "(hcbf.bench.filter_against: for machines whose speed drifts)")
    f.add_argument("--rounds", type=int, default=3, help="with --against: calls per state and version (fastest kept)")
    f.set_defaults(func=_filter)
    pl = bsub.add_parser("pipeline", help="end-to-end latency through a loopback router (starts the stack)")
    pl.add_argument("--duration", type=float, default=20.0, help="seconds measured")
    pl.add_argument("--scenario", default="hard", help="easy | medium | hard | PATH")
    pl.add_argument("--seed", type=int, default=0, help="random seed of the scenario")
    pl.add_argument("--json", dest="json_out", default=None, help="also write the JSON to this file")
    pl.add_argument("--insecure", action="store_true", help="plain TCP instead of mTLS + ACL (to compare)")
    pl.set_defaults(func=_pipeline)
    pe = bsub.add_parser("perception", help="rgbd pipeline stages (pose, deprojection, tracking) on 640x480 input")
    pe.add_argument("--frames", type=int, default=300, help="frames timed")
    pe.add_argument("--width", type=int, default=640, help="image width, px")
    pe.add_argument("--height", type=int, default=480, help="image height, px")
    pe.add_argument("--json", dest="json_out", default=None, help="also write the JSON to this file")
    pe.set_defaults(func=_perception)
    br = bsub.add_parser("bridge", help="shaping stage + each backend's fake on adversarial qdot_safe streams at 1 kHz")
    br.add_argument("--backend", action="append", default=None, help="only this backend (repeatable; default: all)")
    br.add_argument("--loop-s", type=float, default=2.0, help="seconds of wall-time loop per backend (jitter)")
    br.add_argument("--json", dest="json_out", default=None, help="also write the JSON to this file")
    br.set_defaults(func=_bridge)


def _emit(result: dict, path: str | None) -> int:
    if path:
        write_json_atomic(path, result)
    print(json.dumps(result, indent=2))
    return 0


def _bridge(args: argparse.Namespace) -> int:
    from hcbf.bench.bridge import BACKENDS, run

    return _emit(run(tuple(args.backend or BACKENDS), args.loop_s), args.json_out)


def _filter(args: argparse.Namespace) -> int:
    if args.against is not None:
        import sys

        from hcbf.bench.filter_against import AgainstError, compare

        if args.rounds < 1:
            print("hcbf bench filter: --rounds must be >= 1", file=sys.stderr)
            return 2
        try:
            result = compare(args.against, samples=args.samples, seed=args.seed, cases=args.case, rounds=args.rounds)
        except AgainstError as exc:
            print(f"hcbf bench filter: {exc}", file=sys.stderr)
            return 2
        return _emit(result, args.json_out)
    from hcbf.bench.filter import run

    return _emit(run(samples=args.samples, seed=args.seed, cases=args.case), args.json_out)


def _pipeline(args: argparse.Namespace) -> int:
    from hcbf.bench.pipeline import run

    return _emit(run(duration=args.duration, scenario=args.scenario, seed=args.seed, secure=not args.insecure), args.json_out)


def _perception(args: argparse.Namespace) -> int:
    import sys

    from services.perception.pose import POSE_EXTRA_HINT, PoseModelUnavailable

    if args.frames < 1 or args.width < 64 or args.height < 64:
        print("hcbf bench perception: --frames must be >= 1 and the image at least 64x64", file=sys.stderr)
        return 2
    try:
        from hcbf.bench.perception import run

        result = run(frames=args.frames, width=args.width, height=args.height)
    except PoseModelUnavailable as exc:
        print(f"hcbf bench perception: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:  # scikit-image (the test photo) comes with the same extra
        from shared.cli_support import missing_extra

        print(f"hcbf bench perception: {missing_extra(exc) or f'{exc}; {POSE_EXTRA_HINT}'}", file=sys.stderr)
        return 2
    return _emit(result, args.json_out)
