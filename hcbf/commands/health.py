"""``hcbf health --service NAME``: is that service alive? (the compose healthcheck)

::

    hcbf health --service safety --connect tcp/router:7447      # exit 0: alive, 1: not
    hcbf health --service router --connect tcp/10.0.0.5:7447    # exit 0: router reachable

A service is alive when its liveliness token ``hcbf/<cell>/alive/<service>`` exists: one
one-shot liveliness query (``Bus.alive_now``) through the router, repeated until it answers or
``--timeout`` runs out. ``--service router`` only checks that a client session reaches a
router within the timeout.

``--cell`` and ``--connect`` default to the ``bus`` section read from the environment
(``HCBF_BUS__CELL``, ``HCBF_BUS__CONNECT``, see ``docs/config.md``), so inside a service's
container the check looks at the same cell and router as the service itself. The probe is
always a client and never listens, whatever ``HCBF_BUS__MODE`` says.

Exactly one line is printed (stdout when healthy, stderr otherwise). Exit codes follow the
Docker healthcheck convention: 0 healthy, 1 unhealthy -- a bad argument value or a broken
environment is reported as unhealthy (1) too; 2 is reserved by Docker and only argparse usage
errors produce it. The whole check, connecting included, is bounded by ``--timeout``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

from shared.config import BusConfig, ConfigError, load_config  # light: zenoh is imported in check()

ROUTER = "router"
DEFAULT_TIMEOUT_S = 2.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "health",
        help="exit 0 if a service's liveliness token is alive (compose healthcheck)",
        description="Exit 0 if the liveliness token hcbf/<cell>/alive/<service> is alive "
        "(or, for --service router, if a router is reachable); 1 otherwise.",
    )
    add_arguments(p)
    p.set_defaults(func=main)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--service",
        required=True,
        metavar="NAME",
        help="service whose liveliness token to look for (perception, controller, safety, "
        f"robot_bridge, ...), or '{ROUTER}' to check that the router is reachable",
    )
    p.add_argument("--cell", default=None, help="work cell (default: HCBF_BUS__CELL or cell0)")
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="router endpoint (repeatable; default: HCBF_BUS__CONNECT or tcp/127.0.0.1:7447)",
    )
    p.add_argument("--certs", metavar="DIR", default=None,
                   help="certificate directory (identity monitor; default: HCBF_BUS__CERTS)")
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help=f"give up after this many seconds, connecting included (default: {DEFAULT_TIMEOUT_S})",
    )


@dataclass
class _Probe:
    """Only the ``bus`` section: every other ``HCBF_*`` variable is ignored by the loader."""

    bus: BusConfig = field(default_factory=BusConfig)


def probe_config(args: argparse.Namespace, env: Mapping[str, str] | None = None):
    """The :class:`~shared.config.BusConfig` of the probe: env defaults, then the flags.

    Raises :class:`~shared.config.ConfigError` for a bad environment or flag value.
    """
    env = os.environ if env is None else env
    bus = load_config(_Probe, env=env).bus
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise ConfigError("timeout", f"--timeout must be a finite number > 0 seconds, got {args.timeout}")
    bus = dataclasses.replace(
        bus,
        mode="client",
        listen=[],
        connect=list(args.connect) if args.connect else list(bus.connect),
        cell=args.cell if args.cell is not None else bus.cell,
        connect_timeout_ms=max(1, int(args.timeout * 1000)),
        certs=getattr(args, "certs", None) or bus.certs,
    )
    if bus.certs and not bus.identity:
        bus = dataclasses.replace(bus, identity="monitor")
    bus.validate()
    return bus


def target_key(args: argparse.Namespace, bus) -> str | None:
    """``hcbf/<cell>/alive/<service>``, or None for ``--service router``."""
    if args.service == ROUTER:
        return None
    from shared.wire.keys import Keys

    return Keys(bus.cell).liveliness(args.service)


def check(args: argparse.Namespace, env: Mapping[str, str] | None = None) -> tuple[bool, str]:
    """Run the check; returns (healthy, the one line to print)."""
    from shared.bus import Bus, BusError

    start = time.monotonic()
    try:
        bus_cfg = probe_config(args, env)
        key = target_key(args, bus_cfg)
    except (ConfigError, ValueError) as exc:
        return False, f"unhealthy: {exc}"
    deadline = start + args.timeout
    where = ", ".join(bus_cfg.connect)

    # Bus() waits for the router up to connect_timeout_ms; the timer makes the bound hard
    # even if zenoh.open takes longer than asked (Bus raises BusError when `expired` is set).
    expired = threading.Event()
    timer = threading.Timer(args.timeout, expired.set)
    timer.daemon = True
    timer.start()
    try:
        with Bus(bus_cfg, stop_event=expired) as bus:
            if not bus.wait_connected(max(0.0, deadline - time.monotonic())):
                return False, f"unhealthy: no router reachable at {where} within {args.timeout:g} s"
            if key is None:
                routers = bus.routers()
                zid = f" (router {routers[0]})" if routers else ""
                return True, f"healthy: router reachable at {where}{zid}"
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                if key in bus.alive_now(key, timeout=min(remaining, 1.0)):
                    return True, f"healthy: {args.service} is alive ({key} via {where})"
                time.sleep(min(0.1, max(0.0, deadline - time.monotonic())))
            return False, (
                f"unhealthy: no liveliness token {key} via {where} within {args.timeout:g} s"
            )
    except BusError as exc:
        if expired.is_set():
            return False, f"unhealthy: no router reachable at {where} within {args.timeout:g} s"
        return False, f"unhealthy: {exc}"
    except Exception as exc:  # a zenoh error mid-query: still one line and exit 1
        return False, f"unhealthy: {type(exc).__name__}: {exc}"
    finally:
        timer.cancel()


def main(args: argparse.Namespace) -> int:
    healthy, line = check(args)
    print(line, file=sys.stdout if healthy else sys.stderr, flush=True)
    return 0 if healthy else 1
