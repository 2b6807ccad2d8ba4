"""Pipeline benchmark: end-to-end latency through the router on loopback, and achieved rates.

Latency is measured from a body-part message's source timestamp (perception stamps it when
it produces the frame) to the arrival, through the router, of the ``qdot_safe`` computed from
it, at a subscriber on the same router as the bridge. It therefore includes perception's
publish, two router hops, the safety service's wait for its next cycle (up to one period at
``rate_hz``), the filter, and decoding.
"""

from __future__ import annotations

import time

from hcbf.bench.machine import machine_info
from hcbf.stack import Stack, StackMonitor
from shared.bus import Bus


def run(duration: float = 20.0, scenario: str = "hard", seed: int = 0, warmup: float = 3.0,
        secure: bool = True) -> dict:
    with Stack(scenario, seed=seed, cell="bench", insecure=not secure) as stack:
        with Bus(stack.bus_config()) as bus:
            monitor = StackMonitor(bus, stack.cell)
            time.sleep(warmup)
            monitor.latency_ms.clear()
            start_counts = dict(monitor.counts)
            t0 = time.monotonic()
            time.sleep(duration)
            elapsed = time.monotonic() - t0
            rates = monitor.rates(start_counts, elapsed)
            latency = monitor.latency_summary()
            monitor.close()
        codes = stack.stop()
    return {
        "machine": machine_info(),
        "scenario": scenario,
        "secure": secure,
        "duration_s": elapsed,
        "latency_ms": latency,
        "rates_hz": rates,
        "services": {name: {"exit_code": code} for name, code in codes.items()},
    }
