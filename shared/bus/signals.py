"""SIGINT / SIGTERM -> a stop event, the way every hcbf process shuts down."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterable
from typing import Any

__all__ = ["install_signal_handlers"]


def install_signal_handlers(
    stop_event: threading.Event,
    signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM),
) -> dict[int, Any]:
    """Make SIGINT/SIGTERM set ``stop_event``; returns the previous handlers.

    Must be called from the main thread. Services then leave their loop and close the bus in
    ``finally``. A further signal more than one second after the first exits at once
    (``os._exit(128 + signum)``) -- the escape hatch for a loop that does not look at the
    event; repeats within that second are ignored.

    The event is set from a helper thread: ``Event.set()`` directly in a handler can deadlock
    when the signal lands while the main thread holds the event's internal lock (inside
    ``stop_event.wait()``).
    """
    previous: dict[int, Any] = {}
    first_ns: list[int] = []

    def handler(signum: int, _frame: Any) -> None:
        now = time.monotonic_ns()
        if first_ns:
            # Repeats within a second are the same request (``timeout``, ``kill`` of the
            # process group and of the pid, ...); a later one forces the exit.
            if now - first_ns[0] > 1_000_000_000:
                os.write(2, f"signal {signum} again: exiting now\n".encode())
                os._exit(128 + signum)
            return
        first_ns.append(now)
        threading.Thread(target=stop_event.set, name="hcbf-stop", daemon=True).start()

    for sig in signals:
        previous[sig] = signal.signal(sig, handler)
    return previous
