"""``hcbf robot recover``: the operator's request to clear a latched robot fault.

::

    hcbf robot recover [--cell C] [--connect tcp/10.0.0.5:7447] [--certs DIR] [--reason TEXT]

Publishes a ``RecoverRequest`` on ``hcbf/<cell>/robot/recover``. The bridge acts on it only in
mode ``fault`` (a reflex, a lost connection, a second qdot_safe publisher): it recovers the
robot (libfranka's automatic error recovery), clears the fault and waits, at rest, for the
next command from the safety service. Check the arm and its surroundings first. Prints the
bridge's mode afterwards; exit 0 when it left mode fault, 1 otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

from shared.config import BusConfig, ConfigError, load_config


def add_recover(rsub: argparse._SubParsersAction) -> None:
    """``hcbf robot recover`` (registered by ``hcbf.commands.robot``)."""
    r = rsub.add_parser("recover", help="clear a latched robot fault (the bridge must be in mode fault)")
    r.add_argument("--cell", default=None, help="cell (default: HCBF_BUS__CELL or cell0)")
    r.add_argument("--connect", action="append", default=None, help="router endpoint (repeatable)")
    r.add_argument("--certs", default=None, help="certificate directory for a secure bus (passed to the bus config)")
    r.add_argument("--reason", default="operator recover", help="why (logged by the bridge)")
    r.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the bridge")
    r.set_defaults(func=_recover)


def _bus_config(args: argparse.Namespace) -> BusConfig:
    bus = load_config(BusConfig, env_prefix="HCBF_BUS__")
    changes: dict = {"mode": "client", "identity": "operator"}
    if args.cell:
        changes["cell"] = args.cell
    if args.connect:
        changes["connect"] = list(args.connect)
    if args.certs:
        changes["certs"] = args.certs
    bus = dataclasses.replace(bus, **changes)
    bus.validate()
    return bus


def _recover(args: argparse.Namespace) -> int:
    from shared.bus import Bus, BusError
    from shared.wire import Keys, RecoverRequest, RobotMode, RobotState, decode, encode, make_header

    try:
        bus_cfg = _bus_config(args)
    except (ConfigError, ValueError) as exc:
        print(f"hcbf robot recover: {exc}", file=sys.stderr)
        return 1
    keys = Keys(bus_cfg.cell)
    try:
        with Bus(bus_cfg) as bus:
            states = bus.latest(keys.robot_state)
            pub = bus.publisher(keys.robot_recover)
            deadline = time.monotonic() + args.timeout
            while not pub.has_subscribers and time.monotonic() < deadline:
                time.sleep(0.05)
            if not pub.has_subscribers:
                print(f"hcbf robot recover: no robot_bridge listens on {keys.robot_recover}", file=sys.stderr)
                return 1
            pub.put(encode(RecoverRequest(header=make_header(0), reason=args.reason[:200])))
            mode, fault = "unknown", ""
            while time.monotonic() < deadline:
                sample = states.get()
                if sample is not None:
                    st = decode(sample.payload, RobotState)
                    mode, fault = st.mode, st.fault
                    if mode != RobotMode.FAULT:
                        break
                time.sleep(0.05)
    except BusError as exc:
        print(f"hcbf robot recover: {exc}", file=sys.stderr)
        return 1
    if mode == RobotMode.FAULT:
        print(f"hcbf robot recover: the bridge is still in fault: {fault}", file=sys.stderr)
        return 1
    print(f"robot_bridge mode: {mode}")
    return 0
