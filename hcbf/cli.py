"""The hcbf command line.

Each sub-command lives in its own module which exposes ``register(subparsers)``; that function
adds an argparse sub-parser and sets ``func`` to a callable taking the parsed namespace and
returning an exit code. Modules are imported lazily so that ``hcbf sim`` never pays for Zenoh
and ``hcbf router`` never pays for Pinocchio. Help, ``--log-level`` and the message for a
missing optional extra follow :mod:`shared.cli_support`.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from shared.cli_support import (
    ArgumentParser,
    MissingExtra,
    add_log_level_argument,
    configure_logging,
    exit_missing_extra,
    missing_extra,
)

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

#: Sub-commands that hand all their arguments to a service's own parser.
PASSTHROUGH = ("perception", "controller", "safety", "robot_bridge")

#: Log level of the commands that do not set their own (services and the router: INFO).
DEFAULT_LOG_LEVEL = "WARNING"


def version() -> str:
    """The installed distribution's version (importlib.metadata)."""
    from hcbf import __version__

    return __version__


def _add_global_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}",
                        help="print the installed version and exit")
    add_log_level_argument(parser, default=f"INFO for the services and the router, {DEFAULT_LOG_LEVEL} otherwise")


def _command_index(argv: Sequence[str]) -> int:
    """Index of the sub-command name in ``argv`` (after the global options), or len(argv)."""
    i = 0
    while i < len(argv) and argv[i].startswith("-"):
        i += 2 if argv[i] == "--log-level" else 1
    return i


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="hcbf", description=__doc__.splitlines()[0])
    _add_global_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    # Only import the module of the command being run (plus all of them for --help).
    i = _command_index(argv)
    wanted = argv[i] if i < len(argv) and argv[i] in COMMANDS else None
    names = [wanted] if wanted else list(COMMANDS)
    registered: set[str] = set()
    for name in names:
        module_name = COMMANDS[name]
        if module_name in registered:
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # command not built yet
            missing = missing_extra(exc)
            if missing is None:
                raise
            if wanted:
                raise missing
            for other in [n for n, m in COMMANDS.items() if m == module_name]:
                sub.add_parser(other, help=f"(unavailable: {missing})")
            registered.add(module_name)
            continue
        module.register(sub)
        registered.add(module_name)
    return parser


def _run(command: str, func: Callable[[], int | None]) -> int:
    """``func()``, with a missing optional extra reported in one line (exit code 2)."""
    try:
        return int(func() or 0)
    except ImportError as exc:
        return exit_missing_extra(exc, f"hcbf {command}")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    i = _command_index(argv)
    if i < len(argv) and argv[i] in PASSTHROUGH:
        # argparse.REMAINDER would swallow or reject options placed right after the name
        # (``hcbf safety --set ...``); the service parses its own arguments (and configures
        # logging: the global --log-level is handed on).
        from hcbf.commands.services import service_class

        top = ArgumentParser(prog="hcbf")
        _add_global_options(top)
        level = getattr(top.parse_args(argv[:i]), "log_level", None)
        rest = (["--log-level", level] if level else []) + argv[i + 1:]
        return _run(argv[i], lambda: service_class(argv[i]).main(rest))
    try:
        parser = build_parser(argv)
    except MissingExtra as exc:
        print(f"hcbf {argv[i]}: {exc}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    configure_logging(getattr(args, "log_level", None), default=getattr(args, "log_default", DEFAULT_LOG_LEVEL),
                      name=getattr(args, "log_name", "hcbf"))
    return _run(args.command, lambda: args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
