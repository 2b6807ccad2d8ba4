"""A recorded stack run's ``qdot_safe`` as one more case of ``hcbf bench bridge``.

The fixture (``tests/fixtures/bridge/stack_qdot_safe.mcap``, an ``hcbf record`` (MCAP) file
holding only ``qdot_safe``) is what the safety service of a secure ``hcbf.stack.Stack`` running
the demo scenario sent, from its first command on, for ``DEFAULT_S`` seconds: real rates,
jitter, statuses and stops. Re-record it with::

    python -m hcbf.bench.recorded --record tests/fixtures/bridge/stack_qdot_safe.mcap

:func:`services.robot_bridge.adversarial.recorded_events` turns it into adversarial-suite events on the 1 ms grid: each command at
its recorded arrival time, with its recorded sequence number and its recorded state age (the
bridge's check at the point of use sees what it saw live). The recording's end is a safety
service that stops talking: the watchdog and the braking are measured as in the other cases.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

FIXTURE = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "bridge" / "stack_qdot_safe.mcap"
DEFAULT_S = 4.0


def recorded_case(path: str | Path = FIXTURE) -> list:
    """The fixture's commands as adversarial-suite events (``adversarial.recorded_events``)."""
    from services.robot_bridge.adversarial import recorded_events

    return recorded_events(path)


def record_fixture(out: str | Path, duration_s: float = DEFAULT_S, scenario: str = "") -> int:
    """Run a secure stack on the demo scenario and record ``duration_s`` of its ``qdot_safe``."""
    import tempfile
    import threading

    from hcbf.stack import ROOT, Stack
    from shared.bus import Bus
    from shared.recording import RecordingWriter

    scenario = scenario or str(ROOT / "hcbf" / "scenarios" / "demo.yaml")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="hcbf-rec-") as tmp:
        stack = Stack(scenario, cell="rec", workdir=Path(tmp) / "run", certs=Path(tmp) / "certs")
        with stack, Bus(stack.bus_config(identity="recorder")) as bus, \
                RecordingWriter(out, stack.cell, overwrite=True) as writer:
            lock = threading.Lock()
            first: list[float] = []

            def on_sample(rec) -> None:
                with lock:
                    if not first:
                        first.append(time.monotonic())
                    if time.monotonic() - first[0] <= duration_s:
                        writer.write(rec.key, rec.payload)

            from shared.wire import Keys

            sub = bus.subscribe(Keys(stack.cell).qdot_safe, on_sample)
            deadline = time.monotonic() + 90
            while (not first or time.monotonic() - first[0] < duration_s + 0.2) and time.monotonic() < deadline:
                time.sleep(0.1)
            sub.close()
            with lock:
                n = writer.records
    if n == 0:
        raise RuntimeError("no qdot_safe was recorded")
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hcbf.bench.recorded", description=__doc__.splitlines()[0])
    p.add_argument("--record", metavar="OUT", required=True, help="write a new fixture here")
    p.add_argument("--duration", type=float, default=DEFAULT_S)
    args = p.parse_args(argv)
    n = record_fixture(args.record, args.duration)
    print(f"recorded {n} qdot_safe commands to {args.record} ({Path(args.record).stat().st_size} B)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
