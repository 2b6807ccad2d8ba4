"""``hcbf up``: the whole stack in simulation on this machine (router + four services)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from shared.jsonio import json_safe


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="run router + perception + controller + safety + robot_bridge as processes")
    p.add_argument("--scenario", default="hard", help="easy | medium | hard | PATH (the simulated person and task)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the scenario (the simulated person)")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's; 0 = until Ctrl-C)")
    p.add_argument("--json", dest="json_out", default=None, help="write the run summary here")
    p.add_argument("--port", type=int, default=None, help="router port on 127.0.0.1 (default: a free one)")
    p.add_argument("--listen", metavar="ENDPOINT", default=None,
                   help="router endpoint, e.g. tls/127.0.0.1:7447 (overrides --port)")
    p.add_argument("--certs", metavar="DIR", default=None,
                   help="certificate directory, created on first run (default: $XDG_STATE_HOME/hcbf/certs)")
    p.add_argument("--insecure", action="store_true",
                   help="plain TCP, no certificates, no access control (anyone on the router can drive the arm)")
    p.add_argument("--cell", default="up", help="cell name (the key prefix hcbf/CELL/...)")
    p.add_argument("--logs", default=None, help="keep service configs and logs in this folder (default: a temporary one)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from shared.jsonio import write_json_atomic
    from hcbf.stack import Stack, StackMonitor
    from shared.bus import Bus
    from services.scenario import ScenarioError
    from shared.security.certs import CertError

    try:
        stack = Stack(args.scenario, seed=args.seed, cell=args.cell, port=args.port, workdir=args.logs,
                      certs=args.certs, insecure=args.insecure, listen=args.listen)
    except (ScenarioError, ValueError) as exc:  # CertError is a ValueError naming the file
        what = "certificates" if isinstance(exc, CertError) else "bad argument"
        print(f"hcbf up: {exc}" if isinstance(exc, ScenarioError) else f"hcbf up: {what}: {exc}", file=sys.stderr)
        return 2
    tag = "" if stack.secure else "INSECURE | "
    duration = stack.scenario.duration if args.duration is None else args.duration
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    tty = sys.stdout.isatty()
    print(f"hcbf up: router {stack.endpoint}, cell {stack.cell}, scenario {stack.scenario.name} (seed {args.seed}), "
          f"{'until Ctrl-C' if duration == 0 else f'{duration:.0f} s'}; logs in {stack.workdir}")
    if stack.secure:
        made = "created" if stack.certs_created else "using"
        print(f"hcbf up: mTLS + ACL; {made} certificates in {stack.certs}")
    else:
        print("hcbf up: INSECURE: plain TCP, no certificates, no access control (--insecure)")
    summary: dict = {}
    with stack:
        with Bus(stack.bus_config(), stop_event=stop) as bus:
            monitor = StackMonitor(bus, stack.cell)
            t0 = time.monotonic()
            last_counts, last_t = {}, t0
            next_print = t0 + 1.0
            while not stop.is_set():
                now = time.monotonic()
                if duration and now - t0 >= duration:
                    break
                dead = [n for n, p in stack.processes.items() if not p.alive]
                if dead:
                    print(f"\nhcbf up: service(s) exited early: {', '.join(dead)}", file=sys.stderr)
                    for n in dead:
                        print(f"--- {n} log ---\n{stack.processes[n].tail()}", file=sys.stderr)
                    break
                if now >= next_print:
                    rates = monitor.rates(last_counts, now - last_t)
                    last_counts, last_t = dict(monitor.counts), now
                    line = f"{tag}t={now - t0:5.1f}s | {monitor.status_line(rates)}"
                    print(("\r" + line[:200].ljust(200)) if tty else line, end="" if tty else "\n", flush=True)
                    next_print = now + (0.5 if tty else 2.0)
                stop.wait(0.05)
            elapsed = time.monotonic() - t0
            monitor.close()
            summary = {
                "scenario": stack.scenario.name,
                "router": stack.endpoint,
                "certs": str(stack.certs) if stack.secure else None,
                "secure": stack.secure,
                "seed": args.seed,
                "duration_s": elapsed,
                "obstacles": [
                    {"name": n, "priority": monitor.priorities.get(n, -1), "d_min": float(v)}
                    for n, v in sorted(monitor.d_min.items(), key=lambda kv: monitor.priorities.get(kv[0], 0))
                ],
                "commands": int(monitor.counts.get("qdot_safe", 0)),
                "latency_ms": monitor.latency_summary(),
                "rates_hz": {k: v / max(elapsed, 1e-9) for k, v in monitor.counts.items()},
                "bad_messages_seen": monitor.bad,
                "last_safety_status": monitor.last_status.status if monitor.last_status else None,
            }
        codes = stack.stop()
    if tty:
        print()
    summary["services"] = {name: {"exit_code": code} for name, code in codes.items()}
    lat = summary["latency_ms"]
    print(f"hcbf up: {tag}{summary['commands']} commands, latency median {lat['median']:.2f} ms p99 {lat['p99']:.2f} ms; "
          + ", ".join(f"{o['name']} d_min {o['d_min']:.3f} m" for o in summary["obstacles"])
          + "; exit codes " + ", ".join(f"{n} {c['exit_code']}" for n, c in summary["services"].items()))
    if args.json_out:
        write_json_atomic(args.json_out, json_safe(summary))
    ok = all(c["exit_code"] == 0 for c in summary["services"].values())
    return 0 if ok else 1

