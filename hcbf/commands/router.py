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
from pathlib import Path
import threading

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
DEFAULT_LISTEN_TLS = "tls/0.0.0.0:7447"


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
        help=f"endpoint to listen on (repeatable; default: {DEFAULT_LISTEN})",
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
        "(default: 1000); how fast a hung client is dropped is set by the client's own lease",
    )
    p.add_argument(
        "--rest-port",
        type=int,
        default=None,
        metavar="N",
        help="serve a JSON status page on http://REST_HOST:N/status",
    )
    p.add_argument("--rest-host", default="127.0.0.1", help="address for --rest-port")
    p.add_argument("--certs", metavar="DIR", default="",
                   help="certificate directory (hcbf certs init): listen on TLS, require client "
                   "certificates (mTLS) and enforce the cell's ACL (default deny)")
    p.add_argument("--cell", default="cell0", help="the cell whose ACL to enforce (with --certs)")
    p.add_argument("--bridge-backend", default="sim",
                   help="the cell's robot bridge backend: sim | franky | pylibfranka; only with "
                   "sim may replay put commands (anything else counts as a real arm)")
    p.add_argument("--no-audit", action="store_true",
                   help="do not log ACL denials (the audit reads Zenoh's per-message trace log)")
    p.add_argument("--print-config", action="store_true",
                   help="print the router's Zenoh config as JSON (for the eclipse/zenoh image) and exit")
    p.set_defaults(func=main, log_default="INFO", log_name="router")  # logging: hcbf.cli


def zenohd_config(listen: list[str], certs: str, cell: str, bridge_backend: str, lease_ms: int = 1000) -> dict:
    """The router config as a JSON-able dict: what ``--print-config`` writes for zenohd.

    The same settings ``shared.bus.router_config`` gives the Python router (certificate paths
    are written as given: they are paths on the router's host or container)."""
    from shared.security.acl import access_control

    cfg: dict = {
        "mode": "router",
        "listen": {"endpoints": list(listen), "exit_on_failure": True},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": int(lease_ms)}}},
    }
    if certs:
        d = certs.rstrip("/")
        cfg["transport"]["link"]["tls"] = {
            "root_ca_certificate": f"{d}/ca.pem",
            "listen_certificate": f"{d}/router.pem",
            "listen_private_key": f"{d}/router.key",
            "connect_certificate": f"{d}/router.pem",
            "connect_private_key": f"{d}/router.key",
            "enable_mtls": True,
            "close_link_on_expiration": True,
        }
        from shared.security.certs import revoked

        cfg["access_control"] = access_control(cell, bridge_backend, revoked(certs) if Path(certs).is_dir() else ())
        cfg["adminspace"] = {"enabled": True, "permissions": {"read": True, "write": False}}
    return cfg


def main(args: argparse.Namespace) -> int:
    # Imported here so that ``hcbf --help`` does not load zenoh.
    import json

    from shared.bus import BusError, install_signal_handlers, run_router
    from shared.parent_watch import stop_with_parent

    listen = args.listen or [DEFAULT_LISTEN_TLS if args.certs else DEFAULT_LISTEN]
    if args.print_config:
        print(json.dumps(zenohd_config(listen, args.certs, args.cell, args.bridge_backend, args.lease_ms), indent=2))
        return 0
    acl = None
    if args.certs:
        from shared.security.acl import access_control
        from shared.security.audit import AclAudit

        from shared.security.certs import revoked

        try:
            acl = access_control(args.cell, args.bridge_backend, revoked(args.certs))
        except ValueError as exc:
            print(f"hcbf router: {exc}", file=sys.stderr, flush=True)
            return 1
        if not args.no_audit:
            AclAudit().start()  # before the session opens: it owns Zenoh's log output
    stop = threading.Event()
    install_signal_handlers(stop)
    stop_with_parent()  # started by a stack: stop when it dies (shared/parent_watch.py)

    def ready(endpoints: list[str]) -> None:
        extra = f" (status on http://{args.rest_host}:{args.rest_port}/status)" if args.rest_port else ""
        print(f"router listening on {' '.join(endpoints)}{extra}", flush=True)
        if not args.certs:
            print("hcbf router: INSECURE: plain TCP, no client certificates, no access control "
                  "(give --certs DIR)", file=sys.stderr, flush=True)
        else:
            print(f"router: mTLS with {args.certs}, ACL of cell {args.cell} (bridge backend "
                  f"{args.bridge_backend}), default deny", flush=True)

    try:
        run_router(
            listen,
            stop,
            ready,
            connect=args.connect,
            lease_ms=args.lease_ms,
            rest_port=args.rest_port,
            rest_host=args.rest_host,
            certs=args.certs,
            access_control=acl,
        )
    except (BusError, OSError, ValueError) as exc:
        print(f"hcbf router: {exc}", file=sys.stderr, flush=True)
        return 1
    print("router stopped", flush=True)
    return 0
