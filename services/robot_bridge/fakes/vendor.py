"""Shared pieces of the vendor fakes: the real package where installed, the robot clock."""

from __future__ import annotations

import importlib
import threading
import time
from types import ModuleType

from services.robot_bridge.fakes.fci import DELTA_T


def real_module(name: str) -> ModuleType | None:
    """The installed vendor package, or None (the fakes then use stand-ins of the same name)."""
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


class RobotClock:
    """Counts 1 ms robot cycles: ``manual`` (the caller advances it: tests, benchmarks) or in
    wall time (``time.monotonic``, a dry run of the bridge against the fake)."""

    def __init__(self, manual: bool = True) -> None:
        self.manual = manual
        self._t0 = time.monotonic()
        self._manual_cycles = 0
        self._lock = threading.Lock()

    def now_cycles(self) -> int:
        if self.manual:
            return self._manual_cycles
        return int((time.monotonic() - self._t0) / DELTA_T)

    def advance(self, cycles: int = 1) -> None:
        if not self.manual:
            raise RuntimeError("advance() is for a manual robot clock")
        with self._lock:
            self._manual_cycles += int(cycles)

    def sleep_until(self, cycle: int) -> None:
        """Wall-time mode: block until ``cycle`` has begun."""
        if self.manual:
            return
        delay = self._t0 + (cycle + 0.02) * DELTA_T - time.monotonic()  # just past the boundary
        if delay > 0:
            time.sleep(delay)


def reflex_text(error: str) -> str:
    """libfranka's wording of a motion aborted by a reflex."""
    return f'libfranka: Move command aborted: motion aborted by reflex! ["{error}"]'
