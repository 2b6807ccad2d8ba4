"""A bounded queue that drops its OLDEST item when full, and counts what it dropped.

The monitor's subscriber callback only ``put``\\ s here (a lock, an append: a few
microseconds, never blocking on the consumer); the worker takes batches. When the worker
falls behind, the newest data wins: what is shown is late by at most ``maxsize`` samples, and
``dropped`` says how much was skipped.
"""

from __future__ import annotations

import threading
from collections import Counter, deque
from typing import Generic, TypeVar

T = TypeVar("T")

__all__ = ["DropOldestQueue"]


class DropOldestQueue(Generic[T]):
    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = int(maxsize)
        self._items: deque[tuple[str, T]] = deque()
        self._cond = threading.Condition(threading.Lock())
        self.put_count = 0
        self.dropped = 0
        self.dropped_by: Counter[str] = Counter()  # per tag of the dropped items
        self.high_water = 0

    def put(self, item: T, tag: str = "") -> None:
        """Append ``item``; if full, first drop the oldest (never blocks)."""
        with self._cond:
            items = self._items
            if len(items) >= self.maxsize:
                old_tag, _ = items.popleft()
                self.dropped += 1
                self.dropped_by[old_tag] += 1
            items.append((tag, item))
            self.put_count += 1
            n = len(items)
            if n > self.high_water:
                self.high_water = n
            if n == 1:
                self._cond.notify()

    def get_batch(self, max_items: int, timeout: float | None) -> list[T]:
        """Up to ``max_items`` items, oldest first; waits up to ``timeout`` s while empty."""
        with self._cond:
            if not self._items and timeout != 0:
                self._cond.wait(timeout)
            n = min(len(self._items), max_items)
            return [self._items.popleft()[1] for _ in range(n)]

    def wake(self) -> None:
        """Wake a waiting consumer (e.g. to let it see a stop request)."""
        with self._cond:
            self._cond.notify_all()

    def __len__(self) -> int:
        return len(self._items)
