"""``hcbf soak`` and ``hcbf chaos``: long and hostile runs of the secure stack (JSON output)."""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("soak", help="run the secure stack for a long time: RSS growth and deadline misses per service")
    s.add_argument("--duration", type=float, required=True, help="seconds measured (after a warm-up of <= 10 s)")
    s.add_argument("--scenario", default="hard", help="easy | medium | hard | PATH")
    s.add_argument("--seed", type=int, default=0, help="random seed of the scenario")
    s.add_argument("--certs", default=None, help="certificate directory (default: a temporary one)")
    s.add_argument("--json", dest="json_out", default=None, help="also write the JSON to this file")
    s.set_defaults(func=_soak)
    c = sub.add_parser("chaos", help="inject random faults into a secure stack and check the safety invariants")
    c.add_argument("--duration", type=float, required=True, help="seconds of fault injection")
    c.add_argument("--seed", type=int, default=0, help="random seed of the faults and the scenario")
    c.add_argument("--scenario", default="hard", help="easy | medium | hard | PATH")
    c.add_argument("--no-netns", action="store_true", help="never use network namespaces (no link cuts)")
    c.add_argument("--json", dest="json_out", default=None, help="also write the JSON to this file")
    c.set_defaults(func=_chaos)


def _emit(result: dict, path: str | None) -> None:
    from shared.jsonio import json_safe, write_json_atomic

    result = json_safe(result)
    if path:
        write_json_atomic(path, result)
    print(json.dumps(result, indent=2))


def _soak(args: argparse.Namespace) -> int:
    from hcbf.ops.soak import run_soak

    try:
        result = run_soak(args.duration, args.scenario, args.seed, certs=args.certs,
                          progress=lambda line: print(line, file=sys.stderr, flush=True))
    except (ValueError, RuntimeError) as exc:
        print(f"hcbf soak: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    _emit(result.to_json(), args.json_out)
    return 1 if result.extra["exited"] else 0


def _chaos(args: argparse.Namespace) -> int:
    from hcbf.ops.chaos import run_chaos

    try:
        result = run_chaos(args.duration, seed=args.seed, scenario=args.scenario, netns=not args.no_netns,
                           progress=lambda line: print(line, file=sys.stderr, flush=True))
    except (ValueError, RuntimeError) as exc:
        print(f"hcbf chaos: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    _emit(result, args.json_out)
    return 0 if result["invariant_violations"] == 0 else 1
