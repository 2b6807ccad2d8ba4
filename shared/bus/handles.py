"""What a :class:`~shared.bus.Bus` hands out: publishers, subscriptions, tokens, watches.

Each handle wraps one zenoh declaration (``_Entity``); the bus that declared it undeclares it
on close. :class:`Gate` is the size and rate bound a subscription checks before copying a
sample; :class:`Received` is one sample as the subscriber callbacks see it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from enum import StrEnum
from typing import Any, NamedTuple

import zenoh

__all__ = [
    "DropKind",
    "Gate",
    "LatestValue",
    "LivelinessWatch",
    "Publisher",
    "Queryable",
    "Received",
    "Subscription",
    "Token",
]

log = logging.getLogger(__name__)


class Received(NamedTuple):
    """One received sample."""

    key: str
    payload: bytes
    #: ``time.monotonic_ns()`` when the callback ran (for staleness checks).
    recv_ns: int
    #: 1 for the first sample of this subscription, 2 for the next...
    seq: int


class _Entity:
    """Something declared on a session that ``Bus.close`` must undeclare."""

    _zobj: Any = None

    def close(self) -> None:
        zobj, self._zobj = self._zobj, None
        if zobj is not None:
            try:
                zobj.undeclare()
            except Exception:  # session already closed / zenoh error at shutdown
                log.debug("undeclare failed", exc_info=True)

    @property
    def closed(self) -> bool:
        return self._zobj is None


class Publisher(_Entity):
    """A declared publisher; ``put(payload)`` or call it. Puts after close are dropped."""

    def __init__(self, zpub: Any, key: str):
        self._zobj = zpub
        self.key = key

    def put(self, payload: bytes | bytearray | memoryview) -> None:
        zpub = self._zobj
        if zpub is None:
            return
        if isinstance(payload, memoryview):
            payload = payload.tobytes()
        try:
            zpub.put(payload)
        except zenoh.ZError:
            if self._zobj is not None:
                raise

    __call__ = put

    @property
    def has_subscribers(self) -> bool:
        """True when at least one matching subscriber is known (zenoh matching status)."""
        zpub = self._zobj
        return bool(zpub is not None and zpub.matching_status)


class DropKind(StrEnum):
    """Why a :class:`Gate` dropped a sample."""

    OVERSIZE = "oversize"  # larger than the message type's max_bytes
    RATE = "rate"  # over the flood rate limit


class Gate:
    """Size and rate bound checked in the subscriber callback before the payload is copied.

    ``limit`` is a ``shared.wire.limits.Limit`` (or anything with ``max_bytes``,
    ``max_rate_hz``, ``burst``). Dropped samples are counted (``oversize``, ``rate_limited``)
    and reported to ``on_drop(kind, size)`` (``kind`` a :class:`DropKind`); callbacks of one
    subscriber run one at a time, so the bucket needs no lock.
    """

    def __init__(self, limit: Any, on_drop: Callable[[DropKind, int], Any] | None = None) -> None:
        self.max_bytes = int(limit.max_bytes)
        self.rate = float(limit.max_rate_hz)
        self.burst = float(limit.burst)
        self.on_drop = on_drop
        self.oversize = 0
        self.rate_limited = 0
        self._tokens = self.burst
        self._last_ns = time.monotonic_ns()

    def admit(self, size: int, now_ns: int) -> bool:
        if size > self.max_bytes:
            self.oversize += 1
            self._drop(DropKind.OVERSIZE, size)
            return False
        elapsed = max(0, now_ns - self._last_ns)  # never negative (a caller's other clock)
        self._tokens = min(self.burst, self._tokens + elapsed * 1e-9 * self.rate)
        self._last_ns = max(self._last_ns, now_ns)
        if self._tokens < 1.0:
            self.rate_limited += 1
            self._drop(DropKind.RATE, size)
            return False
        self._tokens -= 1.0
        return True

    def _drop(self, kind: DropKind, size: int) -> None:
        if self.on_drop is not None:
            try:
                self.on_drop(kind, size)
            except Exception:
                log.exception("on_drop callback failed")

    @property
    def dropped(self) -> int:
        return self.oversize + self.rate_limited


class LatestValue(_Entity):
    """Keeps only the newest sample of a key expression (thread-safe).

    The zenoh callback stores ``(key, payload, recv_ns, seq)`` under a lock; readers never
    block the network thread for longer than a tuple swap.

    Why a callback and not ``zenoh.handlers.RingChannel(1)``: the ring channel cannot count
    samples nor stamp their arrival, and reading it consumes the sample. Measured here in a
    1 kHz loop (numpy work + sleep) reading a 500 Hz stream, the age of the newest value was
    about the same (median 1.3 ms ring vs 1.5 ms callback, mostly the 2 ms period). A
    callback needs the GIL to run, so do not busy-poll ``get()`` in a tight loop (that adds
    up to the 5 ms GIL switch interval); block in :meth:`wait` or sleep instead. The callback
    thread is ended by ``close()`` (see the notes on exit hangs in :mod:`shared.bus`).
    """

    def __init__(self, key: str, gate: Gate | None = None):
        self.key = key
        self.gate = gate
        self._cond = threading.Condition(threading.Lock())
        self._last: Received | None = None
        self._count = 0

    def _on_sample(self, sample: zenoh.Sample) -> None:
        rec_ns = time.monotonic_ns()
        if self.gate is not None and not self.gate.admit(len(sample.payload), rec_ns):
            return
        payload = sample.payload.to_bytes()
        key = str(sample.key_expr)
        with self._cond:
            self._count += 1
            self._last = Received(key, payload, rec_ns, self._count)
            self._cond.notify_all()

    def get(self) -> Received | None:
        """The newest sample, or ``None`` if nothing arrived yet."""
        return self._last

    @property
    def payload(self) -> bytes | None:
        last = self._last
        return None if last is None else last.payload

    @property
    def count(self) -> int:
        """Number of samples received so far."""
        return self._count

    def age_s(self, now_ns: int | None = None) -> float:
        """Seconds since the newest sample arrived (``inf`` if none)."""
        last = self._last
        if last is None:
            return float("inf")
        return ((time.monotonic_ns() if now_ns is None else now_ns) - last.recv_ns) / 1e9

    def wait(self, timeout: float | None = None, newer_than: int | None = None) -> Received | None:
        """Block until a sample with ``seq > newer_than`` arrives (default: the next one).

        Returns that sample, or ``None`` on timeout or when the subscription is closed.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            floor = self._count if newer_than is None else newer_than
            while self._count <= floor:
                if self.closed:
                    return None
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining if remaining is not None else 0.5)
            return self._last

    def close(self) -> None:
        super().close()
        with self._cond:
            self._cond.notify_all()


class Subscription(_Entity):
    """A subscriber calling ``callback(Received)`` for every sample."""

    def __init__(self, key: str, callback: Callable[[Received], Any], gate: Gate | None = None):
        self.key = key
        self._callback = callback
        self.gate = gate
        self._count = 0

    def _on_sample(self, sample: zenoh.Sample) -> None:
        rec_ns = time.monotonic_ns()
        if self.gate is not None and not self.gate.admit(len(sample.payload), rec_ns):
            return
        self._count += 1  # callbacks of one subscriber run one at a time
        try:
            self._callback(
                Received(str(sample.key_expr), sample.payload.to_bytes(), rec_ns, self._count)
            )
        except Exception:
            log.exception("subscriber callback for %r failed", self.key)

    @property
    def count(self) -> int:
        return self._count


class Token(_Entity):
    """A declared liveliness token; ``close()`` withdraws it."""

    def __init__(self, ztoken: Any, key: str):
        self._zobj = ztoken
        self.key = key


class Queryable(_Entity):
    """A declared queryable answering every query with ``reply()`` (bytes) on ``key``."""

    def __init__(self, key: str, reply: Callable[[], bytes]):
        self.key = key
        self._reply = reply
        self.queries = 0

    def _on_query(self, query: Any) -> None:
        self.queries += 1
        try:
            query.reply(self.key, self._reply())  # the concrete key, whatever was asked
        except Exception:
            log.exception("queryable %r failed to reply", self.key)


class LivelinessWatch(_Entity):
    """Tracks which liveliness tokens matching a key expression are currently alive."""

    def __init__(self, key_expr: str, on_change: Callable[[str, bool], Any] | None):
        self.key_expr = key_expr
        self._on_change = on_change
        self._cond = threading.Condition(threading.Lock())
        self._alive: set[str] = set()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if alive:
                self._alive.add(key)
            else:
                self._alive.discard(key)
            self._cond.notify_all()
        if self._on_change is not None:
            try:
                self._on_change(key, alive)
            except Exception:
                log.exception("liveliness callback for %r failed", self.key_expr)

    @property
    def alive(self) -> frozenset[str]:
        """Keys of the tokens currently alive."""
        with self._cond:
            return frozenset(self._alive)

    def is_alive(self, key: str) -> bool:
        with self._cond:
            return key in self._alive

    def wait_for(self, key: str, alive: bool = True, timeout: float | None = None) -> bool:
        """Block until ``key`` is (``alive=True``) or is not alive; False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while (key in self._alive) != alive:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._cond.wait(remaining if remaining is not None else 0.5)
            return True
