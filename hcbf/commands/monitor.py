"""``hcbf monitor``: show one cell in rerun (same as ``python -m services.monitor``).

::

    hcbf monitor --save out/run.rrd                  # record to a file (open it with `rerun out/run.rrd`)
    hcbf monitor --spawn                             # live viewer on this machine
    hcbf monitor --connect rerun+http://10.0.0.7:9876/proxy --save out/run.rrd
    hcbf monitor --router tcp/10.0.0.5:7447 --cell cell1 --save out/cell1-{time}.rrd

Every option is also a config key (``save``, ``spawn``, ``viewer``, ``bus.connect``,
``bus.cell``, ``state_hz``, ``scene_hz``, ``queue_size``, ...; ``--print-config`` lists them).
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from services.monitor.service import add_monitor_arguments

    p = sub.add_parser(
        "monitor",
        help="show a cell in rerun: live viewer (--spawn / --connect URL) and/or a .rrd file (--save)",
        description="Read-only monitor of one cell: robot, person, commands, safety and bus health in rerun.",
    )
    add_monitor_arguments(p)
    p.set_defaults(func=run, log_default="INFO", log_name="monitor")  # the monitor service's own defaults


def run(args: argparse.Namespace) -> int:
    from services.monitor.service import MonitorService, monitor_argv

    return int(MonitorService.main(monitor_argv(args)) or 0)
