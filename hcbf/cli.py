"""The ``hcbf`` command line.

Each sub-command lives in its own module which exposes ``register(subparsers)``; that function
adds an argparse sub-parser and sets ``func`` to a callable taking the parsed namespace and
returning an exit code. Modules are imported lazily so that ``hcbf sim`` never pays for Zenoh
and ``hcbf router`` never pays for Pinocchio.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# sub-command name -> module providing register(subparsers)
COMMANDS: dict[str, str] = {
    "sim": "hcbf.commands.sim",
    "bench": "hcbf.commands.bench",
    "router": "hcbf.commands.router",
    "up": "hcbf.commands.up",
    "perception": "hcbf.commands.services",
    "controller": "hcbf.commands.services",
    "safety": "hcbf.commands.services",
    "robot_bridge": "hcbf.commands.services",
    "eval": "hcbf.commands.eval",
    "health": "hcbf.commands.health",
    "monitor": "hcbf.commands.monitor",
    "record": "hcbf.commands.record",
    "replay": "hcbf.commands.record",
    "report": "hcbf.commands.record",
    "calibrate": "hcbf.commands.calibrate",
    "robot": "hcbf.commands.robot",
    "certs": "hcbf.commands.certs",
    "soak": "hcbf.commands.ops",
    "chaos": "hcbf.commands.ops",
}


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hcbf", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    # Only import the module of the command being run (plus all of them for --help).
    wanted = [a for a in argv if not a.startswith("-")][:1]
    names = wanted if wanted and wanted[0] in COMMANDS else list(COMMANDS)
    registered: set[str] = set()
    for name in names:
        module_name = COMMANDS[name]
        if module_name in registered:
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # command not built yet
        module.register(sub)
        registered.add(module_name)
    return parser


#: Sub-commands that hand all their arguments to a service's own parser.
PASSTHROUGH = ("perception", "controller", "safety", "robot_bridge")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in PASSTHROUGH:
        # argparse.REMAINDER would swallow or reject options placed right after the name
        # (``hcbf safety --set ...``); the service parses its own arguments instead.
        from hcbf.commands.services import service_class

        return int(service_class(argv[0]).main(argv[1:]) or 0)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
