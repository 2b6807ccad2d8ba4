"""``hcbf soak``: run the secure stack for a long time and measure memory growth and missed deadlines.

Definitions (docs/deploy.md, "Soak"):

* ``rss_start_mb``: a process's resident set size (``/proc/<pid>/statm``) at the end of the
  warm-up (``min(10 s, duration / 4)`` after every service answered its health query: imports,
  JIT-like caches and Zenoh's buffers are allocated by then); ``rss_end_mb`` at the end;
  ``growth_pct = 100 * (end - start) / start``. The router is measured too.
* ``deadline_misses``: ticks of a service's paced loop that started more than one period after
  their due time (``shared.health``), counted by the service itself over the measured window
  (the count at the end minus the count at the end of the warm-up).

A service that exits during the soak is reported (``exited``) and makes the command fail.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hcbf.ops.health import query_health
from shared.health import Health, rss_mb

WARMUP_MAX_S = 10.0
SAMPLE_EVERY_S = 5.0


@dataclass
class SoakResult:
    duration_s: float
    services: dict[str, dict[str, float]]
    deadline_misses: dict[str, int]
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"duration_s": self.duration_s, "services": self.services,
                "deadline_misses": self.deadline_misses, **self.extra}


def _wait_health(bus, cell: str, names: set[str], timeout: float) -> dict[str, Health]:
    deadline = time.monotonic() + timeout
    got: dict[str, Health] = {}
    while time.monotonic() < deadline:
        got.update(query_health(bus, cell))
        if names <= set(got):
            return got
        time.sleep(0.2)
    raise RuntimeError(f"no health reply from {sorted(names - set(got))} within {timeout:.0f} s")


def run_soak(duration_s: float, scenario: str = "hard", seed: int = 0, workdir: str | Path | None = None,
             certs: str | Path | None = None, progress=print) -> SoakResult:
    """Run the stack for ``duration_s`` (after the warm-up) and return the figures."""
    import tempfile

    from hcbf.bench.machine import machine_info
    from hcbf.stack import Stack
    from shared.bus import Bus

    if not duration_s > 0:
        raise ValueError(f"--duration must be > 0 s, got {duration_s}")
    tmp = tempfile.TemporaryDirectory(prefix="hcbf-soak-")
    try:
        stack = Stack(scenario, seed=seed, cell="soak", workdir=workdir or Path(tmp.name) / "run",
                      certs=certs or Path(tmp.name) / "certs")
        with stack, Bus(stack.bus_config()) as bus:
            names = set(stack.processes)
            pids = {n: p.proc.pid for n, p in stack.processes.items()}
            pids["router"] = stack.router.proc.pid
            _wait_health(bus, stack.cell, names, 60.0)
            warmup = min(WARMUP_MAX_S, duration_s / 4)
            time.sleep(warmup)
            start = _wait_health(bus, stack.cell, names, 10.0)
            rss_start = {n: rss_mb(pid) for n, pid in pids.items()}
            rss_peak = dict(rss_start)
            t0 = time.monotonic()
            exited: list[str] = []
            while (elapsed := time.monotonic() - t0) < duration_s:
                time.sleep(min(SAMPLE_EVERY_S, max(0.0, duration_s - elapsed)))
                for n, pid in pids.items():
                    rss_peak[n] = max(rss_peak[n], rss_mb(pid))
                exited = [n for n, p in [*stack.processes.items(), ("router", stack.router)] if not p.alive]
                if exited:
                    break
                progress(f"soak: {time.monotonic() - t0:6.0f}/{duration_s:.0f} s, rss "
                         + " ".join(f"{n} {rss_mb(pid):.0f}" for n, pid in sorted(pids.items())) + " MiB")
            measured = time.monotonic() - t0
            end = _wait_health(bus, stack.cell, names - set(exited), 10.0)
            rss_end = {n: rss_mb(pid) for n, pid in pids.items()}
            bus.close()
            codes = stack.stop()
        services = {
            n: {"rss_start_mb": round(rss_start[n], 2), "rss_end_mb": round(rss_end[n], 2),
                "growth_pct": round(100.0 * (rss_end[n] - rss_start[n]) / rss_start[n], 2) if rss_start[n] else 0.0,
                "rss_peak_mb": round(rss_peak[n], 2)}
            for n in sorted(pids)
        }
        misses = {n: end[n].deadline_misses - start[n].deadline_misses for n in sorted(end)}
        extra = {
            "ticks": {n: end[n].ticks - start[n].ticks for n in sorted(end)},
            "period_ms": {n: round(end[n].period_s * 1e3, 3) for n in sorted(end)},
            "miss_rate": {n: round(misses[n] / max(1, end[n].ticks - start[n].ticks), 6) for n in sorted(end)},
            "max_lateness_ms": {n: round(end[n].max_lateness_ms, 2) for n in sorted(end)},
            "tick_errors": {n: end[n].tick_errors for n in sorted(end)},
            "warmup_s": warmup,
            "exited": exited,
            "exit_codes": codes,
            "scenario": scenario,
            "machine": machine_info(),
        }
        result = SoakResult(round(measured, 3), services, misses, extra)
        return result
    finally:
        tmp.cleanup()
