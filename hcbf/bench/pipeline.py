"""Pipeline benchmark: end-to-end latency through the router on loopback, and achieved rates.

Latency is measured from a body-part message's source timestamp (perception stamps it when
it produces the frame) to the arrival, through the router, of the ``qdot_safe`` computed from
it, at a subscriber on the same router as the bridge. It therefore includes perception's
publish, two router hops, the safety service's wait for its next cycle (up to one period at
``rate_hz``; it wakes early on a new body-part message), the filter, and decoding. It ends at
the *arrival* of the command, not at its application: the bridge applies it at its next 1 kHz
period (at most 1 ms later) through the jerk-limited shaping stage.

Two windows, one after the other on the same running stack: first ``rate_window`` seconds in
which the observer subscribes to every stream (``rates_hz``: the achieved rate of each), then
``duration`` seconds in which it subscribes to ``qdot_safe`` only (the latency and the CPU
figures). The observer's other subscriptions would cost the router and the two cores ~430
deliveries a second that no service of the pipeline needs.

Also reported: ``hops_ms`` (the latency split at safety's command stamp: ``parts_to_command`` =
perception's publish, the first router hop, safety's wake-up and the filter;
``command_to_arrival`` = encode, the second router hop, decode), ``cpu_pct`` (CPU of each
process over the latency window, % of one core) and ``load_avg`` (the machine's 1-minute load
at the start and the end of that window: other jobs on the cores show up here, and in the tail).
"""

from __future__ import annotations

import os
import time

from hcbf.bench.machine import machine_info
from hcbf.stack import Stack, StackMonitor
from shared.bus import Bus


def run(duration: float = 20.0, scenario: str = "hard", seed: int = 0, warmup: float = 3.0,
        secure: bool = True, ready_timeout: float = 90.0, rate_window: float | None = None) -> dict:
    """``warmup`` counts from the first latency sample (the loop closed), which must arrive
    within ``ready_timeout`` seconds of the start (a loaded machine starts the stack slowly).
    ``rate_window`` (default: a quarter of ``duration``, 1-5 s) precedes the latency window."""
    if rate_window is None:
        rate_window = min(5.0, max(1.0, duration / 4))
    with Stack(scenario, seed=seed, cell="bench", insecure=not secure) as stack:
        with Bus(stack.bus_config()) as bus:
            monitor = StackMonitor(bus, stack.cell, distances=False)
            t_start = time.monotonic()
            while not monitor.latency_ms:
                if time.monotonic() - t_start > ready_timeout:
                    dead = {n: p.tail(5) for n, p in stack.processes.items() if not p.alive}
                    raise RuntimeError(f"no qdot_safe computed from a body-part message within {ready_timeout} s"
                                       f"{f'; exited: {dead}' if dead else ''}")
                time.sleep(0.05)
            startup = time.monotonic() - t_start
            time.sleep(warmup)
            start_counts = dict(monitor.counts)
            t_rates = time.monotonic()
            time.sleep(rate_window)
            rates = monitor.rates(start_counts, time.monotonic() - t_rates)
            monitor.commands_only()
            monitor.reset_latency()
            pids = {name: p.proc.pid for name, p in stack.processes.items() if p.proc is not None}
            pids["router"] = stack.router.proc.pid
            pids["bench"] = os.getpid()
            cpu0 = {name: _cpu_s(pid) for name, pid in pids.items()}
            load0 = _load1()
            t0 = time.monotonic()
            time.sleep(duration)
            elapsed = time.monotonic() - t0
            cpu = {name: round(100.0 * (_cpu_s(pid) - cpu0[name]) / elapsed, 1) for name, pid in pids.items()}
            latency, hops = monitor.latency_report()
            monitor.close()
        codes = stack.stop()
    return {
        "machine": machine_info(),
        "scenario": scenario,
        "secure": secure,
        "duration_s": elapsed,
        "rate_window_s": rate_window,
        "startup_s": startup,
        "latency_ms": latency,
        "hops_ms": hops,
        "cpu_pct": cpu,
        "load_avg": {"start": load0, "end": _load1()},
        "rates_hz": rates,
        "services": {name: {"exit_code": code} for name, code in codes.items()},
    }


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (0 if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _load1() -> float:
    try:
        with open("/proc/loadavg") as fh:
            return float(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return float("nan")
