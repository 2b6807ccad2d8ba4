"""``hcbf record`` / ``hcbf replay`` / ``hcbf report``: bus recordings of a cell.

::

    hcbf record --out run1.mcap [--cell C] [--connect EP] [--duration S]
    hcbf record convert OLD.hcbfrec NEW.mcap [--overwrite]
    hcbf replay run1.mcap [--speed X] [--only body_parts,robot_state] [--connect EP]
                [--cell OTHER] [--restamp] [--force]
    hcbf report run1.mcap [--plot risk.png] [--json risk.json] [--rerun run1.rrd]

Recordings are MCAP files (``shared.recording``); ``record convert`` rewrites a recording of
the format before MCAP (a concatenated-msgpack stream, ``shared.recording_v1``) as MCAP, with
the same keys, receive times and payload bytes.

``--cell`` and ``--connect`` default to ``HCBF_BUS__CELL`` / ``HCBF_BUS__CONNECT`` (else
``cell0`` and ``tcp/127.0.0.1:7447``). Formats and timing: ``hcbf.observe.record``,
``hcbf.observe.report``, ``shared.recording``, docs/observability.md.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from dataclasses import dataclass, field

from shared.config import BusConfig  # light: zenoh is imported by the commands that need it
from shared.jsonio import json_safe


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="write every message of a cell to an MCAP recording (with receive times)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="recording to create, MCAP (never overwritten without --overwrite); required")
    _bus_arguments(p)
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run_record)
    rsub = p.add_subparsers(dest="record_action", metavar="ACTION")
    c = rsub.add_parser("convert", help="rewrite a recording of the format before MCAP (msgpack stream) as MCAP")
    c.add_argument("old", metavar="OLD", help="recording in the old format (e.g. run1.hcbfrec)")
    c.add_argument("new", metavar="NEW", help="MCAP recording to create (e.g. run1.mcap)")
    c.add_argument("--overwrite", action="store_true", help="replace NEW if it exists")
    c.set_defaults(func=run_convert)

    p = sub.add_parser("replay", help="republish a recording with its original timing")
    p.add_argument("file", metavar="FILE", help="recording written by hcbf record")
    p.add_argument("--speed", type=float, default=1.0, help="time scale (2 = twice as fast)")
    p.add_argument("--only", action="append", default=None, metavar="KEYS",
                   help="streams to replay, comma separated (body_parts, robot_state, qdot_perf, qdot_safe, "
                   "safety_status, perception_status, or keys below the cell); repeatable")
    p.add_argument("--connect", metavar="ENDPOINT", default=None, help="router endpoint (default: HCBF_BUS__CONNECT)")
    p.add_argument("--cell", default=None, help="replay into this cell instead of the recorded one")
    p.add_argument("--restamp", action="store_true",
                   help="shift every time stamp inside the messages to the replay clock (fresh for staleness checks)")
    p.add_argument("--force", action="store_true",
                   help="replay streams even if a live service of the target cell publishes them too")
    p.add_argument("--wait", type=float, default=10.0, metavar="S", help="wait this long for the router")
    p.add_argument("--certs", metavar="DIR", default=None,
                   help="certificate directory (identity replay; default: HCBF_BUS__CERTS)")
    p.add_argument("--json", dest="json_out", default=None, help="write the replay statistics here")
    p.set_defaults(func=run_replay)

    p = sub.add_parser("report", help="risk summary of a recording: distances, relaxation, stops, latency")
    p.add_argument("file", metavar="FILE", help="recording written by hcbf record")
    p.add_argument("--plot", default=None, metavar="OUT.png", help="also plot it (needs matplotlib)")
    p.add_argument("--json", dest="json_out", default=None, help="write the summary as JSON")
    p.add_argument("--rerun", default=None, metavar="OUT.rrd", help="also write the monitor's rerun pictures of it")
    p.add_argument("--close", type=float, default=0.1, metavar="M", help="distance counted as close (m)")
    p.set_defaults(func=run_report)


def _bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cell", default=None, help="cell to record (default: HCBF_BUS__CELL or cell0)")
    p.add_argument("--connect", metavar="ENDPOINT", default=None, help="router endpoint (default: HCBF_BUS__CONNECT)")
    p.add_argument("--wait", type=float, default=10.0, metavar="S", help="wait this long for the router")
    p.add_argument("--certs", metavar="DIR", default=None,
                   help="certificate directory (identity recorder; default: HCBF_BUS__CERTS)")


@dataclass
class _BusOnly:
    """Only the ``bus`` section, read from the environment (``HCBF_BUS__*``)."""

    bus: BusConfig = field(default_factory=BusConfig)


def _bus_config(args: argparse.Namespace, cell: str | None = None):
    from shared.config import ConfigError, load_config

    try:
        bus = load_config(_BusOnly, env=os.environ).bus
    except ConfigError as exc:
        raise SystemExit(f"hcbf {args.command}: {exc}") from None
    bus.mode = "client"
    bus.listen = []
    if args.connect:
        bus.connect = [args.connect]
    if cell:
        bus.cell = cell
    if getattr(args, "certs", None):
        bus.certs = args.certs
    if bus.certs and not bus.identity:
        bus.identity = "replay" if args.command == "replay" else "recorder"
    if args.command == "replay":
        # One priority for every key: a real_time robot_state would overtake the other keys
        # and the replay would no longer keep the recorded order.
        bus.realtime, bus.express = [], []
    bus.connect_timeout_ms = int(max(0.0, args.wait) * 1000)
    bus.validate()
    return bus


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: threading.Thread(target=stop.set, daemon=True).start())
    return stop


def _write_json(path: str, data: dict) -> None:
    from shared.jsonio import write_json_atomic

    write_json_atomic(path, data)


def run_convert(args: argparse.Namespace) -> int:
    import warnings

    from shared.recording import RecordingError, RecordingTruncatedWarning
    from shared.recording_v1 import convert

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RecordingTruncatedWarning)  # reported below
            n, truncated = convert(args.old, args.new, overwrite=args.overwrite)
    except FileExistsError:
        print(f"hcbf record convert: {args.new} exists (use --overwrite to replace it)", file=sys.stderr)
        return 2
    except (RecordingError, OSError) as exc:
        print(f"hcbf record convert: {exc}", file=sys.stderr)
        return 2
    print(f"hcbf record convert: {n} messages from {args.old} to {args.new}"
          + (" (the old file's truncated last record was left out)" if truncated else ""), flush=True)
    return 0


def run_record(args: argparse.Namespace) -> int:
    from hcbf.observe.record import record
    from shared.bus import Bus, BusError

    if not args.out:
        print("hcbf record: --out FILE is required (or: hcbf record convert OLD NEW)", file=sys.stderr)
        return 2
    if args.duration is not None and args.duration <= 0:
        print("hcbf record: --duration must be > 0", file=sys.stderr)
        return 2
    bus_cfg = _bus_config(args, args.cell)
    stop = _stop_on_signals()

    def progress(st) -> None:
        if not args.quiet:
            print(f"hcbf record: {st.records} messages, {st.bytes / 1e6:.1f} MB, {st.duration_s:.0f} s", flush=True)

    try:
        with Bus(bus_cfg, stop_event=stop) as bus:
            print(f"hcbf record: cell {bus_cfg.cell} via {', '.join(bus_cfg.connect)} -> {args.out}", flush=True)
            stats = record(bus, bus_cfg.cell, args.out, duration_s=args.duration, stop_event=stop,
                           overwrite=args.overwrite, on_progress=progress)
    except FileExistsError:
        print(f"hcbf record: {args.out} exists (use --overwrite to replace it)", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"hcbf record: cannot write {args.out}: {exc}", file=sys.stderr)
        return 2
    except BusError as exc:
        if stop.is_set():
            return 0
        print(f"hcbf record: {exc}", file=sys.stderr)
        return 1
    print(
        f"hcbf record: wrote {stats.records} messages in {stats.duration_s:.1f} s to {stats.path} ("
        + (", ".join(f"{k} {v}" for k, v in sorted(stats.per_stream.items())) or "nothing received")
        + ")",
        flush=True,
    )
    return 0 if not stats.write_errors else 1


def run_replay(args: argparse.Namespace) -> int:
    from hcbf.observe.record import ReplayConflict, replay
    from shared.bus import Bus, BusError
    from shared.recording import RecordingError, open_recording

    try:
        header = open_recording(args.file)
        header.close()
    except (RecordingError, OSError) as exc:
        print(f"hcbf replay: {exc}", file=sys.stderr)
        return 2
    if not (args.speed > 0):
        print("hcbf replay: --speed must be > 0", file=sys.stderr)
        return 2
    bus_cfg = _bus_config(args, args.cell or header.header.cell)
    stop = _stop_on_signals()
    try:
        with Bus(bus_cfg, stop_event=stop) as bus:
            stats = replay(bus, args.file, speed=args.speed, only=args.only, cell=args.cell,
                           restamp=args.restamp, force=args.force, stop_event=stop)
    except ReplayConflict as exc:
        print(f"hcbf replay: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # --only
        print(f"hcbf replay: {exc}", file=sys.stderr)
        return 2
    except BusError as exc:
        if stop.is_set():
            return 0
        print(f"hcbf replay: {exc}", file=sys.stderr)
        return 1
    late = stats.lateness_ms
    print(
        f"hcbf replay: {stats.total} messages from {stats.source_cell} into {stats.target_cell} in "
        f"{stats.duration_s:.2f} s (recording {stats.recording_span_s:.2f} s, speed x{stats.speed:g}); "
        f"lateness p50 {late.get('median', float('nan')):.2f} ms p99 {late.get('p99', float('nan')):.2f} ms"
        + (" (stopped early)" if stats.stopped else ""),
        flush=True,
    )
    if args.json_out:
        _write_json(args.json_out, json_safe(stats.to_dict()))
    return 0


def run_report(args: argparse.Namespace) -> int:
    from hcbf.observe.report import format_report, plot_report, report
    from shared.cli_support import require_extra
    from shared.recording import RecordingError

    if args.plot:
        require_extra("eval", "matplotlib", what="--plot")
    try:
        rep = report(args.file, close_m=args.close)
    except (RecordingError, OSError) as exc:
        print(f"hcbf report: {exc}", file=sys.stderr)
        return 2
    print(format_report(rep))
    if rep.truncated:
        print(f"hcbf report: warning: {rep.truncated}", file=sys.stderr)
    if args.json_out:
        _write_json(args.json_out, rep.to_dict())
    if args.plot:
        try:
            plot_report(rep, args.plot)
        except RuntimeError as exc:
            print(f"hcbf report: {exc}", file=sys.stderr)
            return 1
    if args.rerun:
        from services.monitor.dispatch import recording_to_rrd

        recording_to_rrd(args.file, args.rerun)
        print(f"hcbf report: rerun recording written to {args.rerun}")
    return 0

