"""Helpers the integration tests share: bounded waits, bus clients, reading a child's output.

Import as ``from support import ...``: ``tests/`` is on ``sys.path`` because pytest inserts the
directory of ``tests/conftest.py`` (the tests are not a package). Every wait here is a bounded
polling loop; none sleeps longer than its step.
"""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from shared.bus import Bus
from shared.config import BusConfig

__all__ = ["REPO", "client", "readline_within", "wait_for", "wait_until"]

#: The repository root (the working directory of every child process the tests start).
REPO = Path(__file__).resolve().parents[1]

T = TypeVar("T")


def wait_until(pred: Callable[[], bool], timeout: float, step: float = 0.005) -> bool:
    """Poll ``pred`` every ``step`` seconds; True as soon as it holds, False after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() >= deadline:
            return False
        time.sleep(step)
    return True


def wait_for(predicate: Callable[[], T], timeout: float, what: str, step: float = 0.02) -> T:
    """The first truthy value of ``predicate`` within ``timeout``; AssertionError naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def client(endpoint: str, cell: str, **bus: Any) -> Bus:
    """A bus session of ``cell`` connected to ``endpoint`` (more ``BusConfig`` fields as keywords)."""
    return Bus(BusConfig(connect=[endpoint], cell=cell, **bus))


def readline_within(proc: subprocess.Popen[str], timeout: float) -> str:
    """One line of ``proc``'s stdout, or ``""`` if none arrives within ``timeout`` (or at EOF)."""
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    return out[0] if out else ""
