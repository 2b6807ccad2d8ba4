"""``hcbf router``: run a Zenoh router from Python.

There is no ``zenohd`` binary on PyPI; a Python session in ``router`` mode does the same job
for local runs and tests::

    hcbf router                                   # tcp/0.0.0.0:7447
    python -m hcbf.cli router --listen tcp/127.0.0.1:17447

It prints ``router listening on <endpoints>`` once it accepts connections, runs until SIGINT or
SIGTERM and then closes cleanly (exit code 0). Exit code 1 if it cannot listen (port taken).
``--rest-port`` serves a small read-only JSON status page (``GET /status``: zid, connected
routers/peers/clients); the zenohd REST plugin itself is not available from Python.
"""

from __future__ import annotations

import argparse
import sys
import threading

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "router",
        help="run a Zenoh router (Python session in router mode)",
        description="Run a Zenoh router (a Python session in router mode) until SIGINT/SIGTERM.",
    )
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN})",
    )
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=[],
        help="another router to connect to (repeatable), for one router per host",
    )
    p.add_argument(
        "--lease-ms",
        type=int,
        default=1000,
        help="transport lease of the router: clients drop a hung router after this long "
        "(default 1000); how fast a hung client is dropped is set by the client's own lease",
    )
    p.add_argument(
        "--rest-port",
        type=int,
        default=None,
        metavar="N",
        help="serve a JSON status page on http://REST_HOST:N/status",
    )
    p.add_argument("--rest-host", default="127.0.0.1", help="address for --rest-port")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    # Imported here so that ``hcbf --help`` does not load zenoh.
    from shared.bus import BusError, install_signal_handlers, run_router

    listen = args.listen or [DEFAULT_LISTEN]
    stop = threading.Event()
    install_signal_handlers(stop)

    def ready(endpoints: list[str]) -> None:
        extra = f" (status on http://{args.rest_host}:{args.rest_port}/status)" if args.rest_port else ""
        print(f"router listening on {' '.join(endpoints)}{extra}", flush=True)

    try:
        run_router(
            listen,
            stop,
            ready,
            connect=args.connect,
            lease_ms=args.lease_ms,
            rest_port=args.rest_port,
            rest_host=args.rest_host,
        )
    except (BusError, OSError, ValueError) as exc:
        print(f"hcbf router: {exc}", file=sys.stderr, flush=True)
        return 1
    print("router stopped", flush=True)
    return 0
