"""``hcbf bench bridge``: the shaping stage and each backend's fake on the adversarial suite.

Every backend runs in its own process (franky and pylibfranka cannot be imported into one:
pybind11 "Duration already registered"). Per backend: the adversarial cases of
``services.robot_bridge.adversarial`` plus one recorded stack run (``hcbf.bench.recorded``:
the qdot_safe a secure stack's safety service really sent) at 1 kHz on a manual robot clock (libfranka's checks on
every command), and ``loop_us``: the period jitter ``|actual period - 1 ms|`` of the bridge's
control loop run in wall time for ``loop_s`` seconds (sim: the service's own pacing; the
others on the fake's robot clock). Top-level figures are the worst over the backends.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

BACKENDS = ("sim", "franky", "pylibfranka")


def run_backend(backend: str, loop_s: float = 2.0) -> dict:
    """The figures of one backend (in this process)."""
    from hcbf.bench.recorded import FIXTURE
    from services.robot_bridge.adversarial import cases, run_case

    # the adversarial suite plus one recorded secure stack run (hcbf.bench.recorded)
    results = {name: run_case(backend, events) for name, events in cases(recorded=FIXTURE).items()}
    acc = np.max([r.max_abs_acc for r in results.values()], axis=0)
    jerk = np.max([r.max_abs_jerk for r in results.values()], axis=0)
    rests = [r.time_to_rest_ms for r in results.values() if r.time_to_rest_ms is not None]
    excess = [r.time_to_rest_ms - r.ideal_rest_ms for r in results.values() if r.time_to_rest_ms is not None]
    loop = _loop_jitter_us(backend, loop_s)
    from services.robot_bridge.config import RobotBridgeConfig

    cfg = RobotBridgeConfig()
    return {
        "sequences": len(results),
        "limit_acc": cfg.max_acceleration,
        "limit_jerk": cfg.max_jerk,
        # Rounded to 1e-6: finite differences of a stream exactly at the limit carry ~1e-14 noise.
        "max_abs_acc": round(float(acc.max()), 6),
        "max_abs_jerk": round(float(jerk.max()), 6),
        "per_joint": {"max_abs_acc": acc.round(4).tolist(), "max_abs_jerk": jerk.round(2).tolist()},
        "reflex_errors": int(sum(r.reflex_errors for r in results.values())),
        "reflexes": sorted({e for r in results.values() for e in r.errors}),
        "time_to_rest_ms": {"median": float(np.median(rests)), "max": float(np.max(rests)),
                            "max_over_minimum": float(np.max(excess))},
        "loop_us": loop,
        "missed_cycle_rate": float(max(r.missed_cycle_rate for r in results.values())),
        "cases": {n: {"reflex_errors": r.reflex_errors, "time_to_rest_ms": r.time_to_rest_ms,
                      "minimum_ms": r.ideal_rest_ms} for n, r in results.items()},
    }


def _loop_jitter_us(backend: str, seconds: float) -> dict:
    """Period jitter of the bridge's control loop against the backend, in wall time."""
    from services.robot_bridge.adversarial import make_bridge

    now = [time.monotonic_ns()]
    bridge, _, tick = make_bridge(backend, now)
    be = bridge.backend
    if backend != "sim":
        be.vendor.clock.manual = False  # the fake robot on the wall clock: readOnce paces
        be.vendor.clock._t0 = time.monotonic()
        be.vendor.clock._manual_cycles = 0
        tick = lambda: None  # noqa: E731
    else:
        be.clock = time.monotonic_ns
    bridge.start_robot()
    stamps = []
    period = 1_000_000
    nxt = time.monotonic_ns()
    end = nxt + int(seconds * 1e9)
    while True:
        t = time.monotonic_ns()
        if t >= end:
            break
        stamps.append(t)
        bridge.step(t)
        if not be.paces_loop:
            nxt += period
            d = nxt - time.monotonic_ns()
            if d > 0:
                time.sleep(d / 1e9)
    jit = np.abs(np.diff(stamps) - period) / 1e3
    return {"median": float(np.median(jit)), "p99": float(np.percentile(jit, 99)), "max": float(jit.max())}


def run(backends: tuple[str, ...] = BACKENDS, loop_s: float = 2.0) -> dict:
    per = {}
    for b in backends:
        proc = subprocess.run(
            [sys.executable, "-m", "hcbf.bench.bridge", b, str(loop_s)], capture_output=True, text=True, timeout=600
        )
        if proc.returncode != 0:
            raise RuntimeError(f"bench bridge {b} failed:\n{proc.stderr[-2000:]}")
        per[b] = json.loads(proc.stdout)
    worst = lambda key: max(per[b][key] for b in per)  # noqa: E731
    from hcbf.bench.machine import machine_info

    return {
        "sequences": sum(per[b]["sequences"] for b in per),
        "limit_acc": worst("limit_acc"),
        "limit_jerk": worst("limit_jerk"),
        "max_abs_acc": worst("max_abs_acc"),
        "max_abs_jerk": worst("max_abs_jerk"),
        "per_joint": {
            k: np.max([per[b]["per_joint"][k] for b in per], axis=0).tolist() for k in ("max_abs_acc", "max_abs_jerk")
        },
        "reflex_errors": sum(per[b]["reflex_errors"] for b in per),
        "time_to_rest_ms": {k: max(per[b]["time_to_rest_ms"][k] for b in per) for k in ("median", "max", "max_over_minimum")},
        "loop_us": {k: max(per[b]["loop_us"][k] for b in per) for k in ("median", "p99", "max")},
        "backends": per,
        "machine": machine_info(),
    }


if __name__ == "__main__":  # one backend per process
    import logging

    logging.disable(logging.WARNING)
    print(json.dumps(run_backend(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 2.0)))
