"""``hcbf perception|controller|safety|robot_bridge``: run one service in this process.

Each is the same as ``python -m services.<name>``; every argument after the service name goes
to that service (``--config``, ``--set``, ``--print-config``, ``-v``).
"""

from __future__ import annotations

import argparse
import importlib

SERVICES = {
    "perception": "services.perception.service:PerceptionService",
    "controller": "services.controller.service:ControllerService",
    "safety": "services.safety.service:SafetyService",
    "robot_bridge": "services.robot_bridge.service:RobotBridgeService",
}


def service_class(name: str):
    module, cls = SERVICES[name].split(":")
    return getattr(importlib.import_module(module), cls)


def register(sub: argparse._SubParsersAction) -> None:
    for name in SERVICES:
        p = sub.add_parser(name, help=f"run the {name} service (see --help after the name)", add_help=False)
        p.add_argument("service_args", nargs=argparse.REMAINDER, help=f"arguments of the service (hcbf {name} --help)")
        p.set_defaults(func=lambda args, _name=name: service_class(_name).main(args.service_args))
