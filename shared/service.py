"""The skeleton every hcbf service shares: config, bus, liveliness, a paced loop, clean exit.

A service is a small class::

    class SafetyService(Service):
        name = "safety"
        config_class = SafetyServiceConfig

        def setup(self, bus: Bus, keys: Keys) -> None:    # declare inputs and outputs
            ...
        def tick(self, now_ns: int) -> None:              # one cycle, at config.rate_hz
            ...

and its ``__main__`` is ``sys.exit(SafetyService.main())``. ``main`` parses ``--config``,
``--set`` and ``--print-config`` (see ``shared.config``), installs SIGINT/SIGTERM handlers,
opens the bus in client mode (waiting for the router, but not past a signal), declares the
liveliness token ``hcbf/<cell>/alive/<name>``, runs ``tick`` at the configured rate until
stopped, and always closes the bus (undeclaring every subscriber first: a callback
subscriber left declared hangs the interpreter at exit). An exception in ``tick`` is logged
and counted, never fatal: a service keeps going with what it has.

Inputs are read with :class:`Inbox`: the newest sample of a key, decoded and validated with
``shared.wire``; a bad message is counted and logged once per burst (:class:`BadMessages`),
and the last good message is kept.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

from shared.bus import Bus, BusError, DropKind, Gate, Received, install_signal_handlers
from shared.health import Health, rss_mb
from shared.cli_support import ArgumentParser, add_log_level_argument, configure_logging, exit_missing_extra
from shared.config import ConfigError, add_config_arguments, config_from_args, dump_config
from shared.parent_watch import stop_with_parent
from shared.wire import Keys, WireError, decode
from shared.wire.limits import limit_for

M = TypeVar("M")
log = logging.getLogger("hcbf")

#: Longest idle wait done as a plain sleep rather than on the stop event (``Service.idle``).
SHORT_IDLE_S = 0.002


class BadMessages:
    """Counts rejected messages per input and logs the first of each burst.

    A burst ends after ``quiet_s`` without a bad message on that input; the next bad message
    is logged again together with how many were suppressed.
    """

    def __init__(self, service: str, quiet_s: float = 1.0) -> None:
        self.service = service
        self.quiet_s = quiet_s
        self.counts: dict[str, int] = {}
        self._last_ns: dict[str, int] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def record(self, name: str, error: BaseException, what: str | None = None) -> None:
        """Count one failure of ``name``; ``what`` describes it in the log (default: a
        rejected message on that input)."""
        now = time.monotonic_ns()
        with self._lock:
            self.counts[name] = self.counts.get(name, 0) + 1
            last = self._last_ns.get(name)
            self._last_ns[name] = now
            if last is not None and (now - last) / 1e9 < self.quiet_s:
                self._suppressed[name] = self._suppressed.get(name, 0) + 1
                return
            suppressed = self._suppressed.pop(name, 0)
        more = f" ({suppressed} more suppressed in the previous burst)" if suppressed else ""
        what = what or f"rejected message on {name}"
        log.warning("%s: %s (%d so far): %s: %s%s", self.service, what, self.counts[name], type(error).__name__, error, more)

    def count(self, name: str) -> int:
        with self._lock:
            return self.counts.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


@dataclass
class Inbound(Generic[M]):
    """The newest valid message of an input and when it arrived."""

    message: M
    recv_ns: int  # time.monotonic_ns() at arrival


class Inbox(Generic[M]):
    """Newest valid message of one key, bounded and decoded on the subscriber's thread.

    Every sample passes the key's :class:`~shared.bus.Gate` first (size cap and flood rate
    limit of its message type, ``shared.wire.limits``: checked before the payload is even
    copied), then is decoded and validated in the zenoh callback -- never on the service's
    control thread, which only swaps in the newest good message. Rejected and dropped samples
    are counted in ``bad`` (dropped ones as ``<name>.dropped``).
    """

    def __init__(
        self, bus: Bus, key: str, message_type: type[M], name: str, bad: BadMessages, limit: Any = None,
        admit: Any = None,
    ) -> None:
        self.key = key
        self.name = name
        self.message_type = message_type
        self._bad = bad
        self._cond = threading.Condition(threading.Lock())
        self._count = 0  # admitted samples (valid or not)
        self._seen = 0
        self._good: Inbound[M] | None = None
        #: ``admit(message, recv_ns) -> bool``: a decoded message it refuses is not kept and is
        #: counted as ``<name>.refused`` (e.g. ``shared.sequence.SequenceGuard``).
        self._admit = admit
        self.gate = Gate(limit if limit is not None else limit_for(message_type), self._on_drop)
        self._sub = bus.subscribe(key, self._on_sample, gate=self.gate)

    def _on_drop(self, kind: DropKind, size: int) -> None:
        what = "oversize message dropped unread" if kind is DropKind.OVERSIZE else "flood: message dropped (rate limit)"
        self._bad.record(f"{self.name}.dropped", ValueError(f"{size} B on {self.key}"), what=what)

    def _on_sample(self, rec: Received) -> None:
        try:
            good: Inbound[M] | None = Inbound(decode(rec.payload, self.message_type), rec.recv_ns)
        except WireError as exc:
            self._bad.record(self.name, exc)
            good = None
        if good is not None and self._admit is not None and not self._admit(good.message, rec.recv_ns):
            self._bad.record(f"{self.name}.refused", ValueError(f"seq {getattr(good.message.header, 'seq', '?')}"),
                             what="message refused (sequence did not advance: a second publisher?)")
            good = None
        with self._cond:
            self._count += 1
            if good is not None:
                self._good = good
            self._cond.notify_all()

    @property
    def dropped(self) -> int:
        return self.gate.dropped

    def poll(self) -> Inbound[M] | None:
        """The newest *valid* message (no decoding here)."""
        self._seen = self._count
        return self._good

    def wait(self, timeout: float) -> Inbound[M] | None:
        """Block until a new sample arrives (or ``timeout``), then ``poll``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._count <= self._seen:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._sub.closed:
                    break
                self._cond.wait(remaining)
        return self.poll()

    def age_s(self, now_ns: int | None = None) -> float:
        """Seconds since the newest *valid* message arrived (inf if none)."""
        good = self._good
        if good is None:
            return float("inf")
        return ((time.monotonic_ns() if now_ns is None else now_ns) - good.recv_ns) / 1e9


class Service:
    """Base class: subclasses set ``name`` and ``config_class`` and implement setup/tick."""

    name: ClassVar[str] = "service"
    config_class: ClassVar[type] = object
    #: Certificate identity of this service (default: its name), see shared.security.identities.
    identity: ClassVar[str] = ""

    def __init__(self, config: Any, stop_event: threading.Event | None = None) -> None:
        self.config = config
        self.stop_event = stop_event or threading.Event()
        self.keys = Keys(config.bus.cell)
        self.bad = BadMessages(self.name)
        self.tick_errors = 0
        self.ticks = 0
        #: Ticks that started more than one period after their due time (shared.health).
        self.deadline_misses = 0
        self.max_lateness_ns = 0
        self._seq: dict[str, int] = {}

    # -- to implement ------------------------------------------------------------------
    @property
    def period_s(self) -> float:
        return 1.0 / float(self.config.rate_hz)

    def setup(self, bus: Bus, keys: Keys) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def tick(self, now_ns: int) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def teardown(self) -> None:
        """Called once after the loop ends, before the bus closes (e.g. a last stop command)."""

    def idle(self, timeout_s: float) -> None:
        """Wait until the next cycle. Override to wake early on an input (event-driven).

        A wait of at most ``SHORT_IDLE_S`` is a plain sleep (the loop sees the stop event at its
        next tick, within that time): ``Event.wait`` costs ~45 us of CPU a call on the 2-core
        VM against ~25 us for ``time.sleep``, which at the bridge's 1 kHz is 2 % of a core."""
        if timeout_s <= SHORT_IDLE_S:
            time.sleep(timeout_s)
        else:
            self.stop_event.wait(timeout_s)

    # -- helpers -----------------------------------------------------------------------
    def next_seq(self, stream: str) -> int:
        seq = self._seq.get(stream, 0)
        self._seq[stream] = seq + 1
        return seq

    def inbox(self, bus: Bus, key: str, message_type: type[M], name: str) -> Inbox[M]:
        return Inbox(bus, key, message_type, name, self.bad)

    # -- running -----------------------------------------------------------------------
    def health(self) -> Health:
        """This loop's health (answered on ``hcbf/<cell>/health/<name>``)."""
        return Health(self.name, os.getpid(), self.ticks, self.deadline_misses, self.tick_errors,
                      self.period_s, self.max_lateness_ns / 1e6, rss_mb())

    def run(self, bus: Bus) -> None:
        """Run the paced loop on an open bus until ``stop_event`` is set."""
        bus.declare_liveliness(self.keys.liveliness(self.name))
        # One token per session too: Zenoh merges equal keys, so only these can be counted.
        bus.declare_liveliness(self.keys.instance(self.name, bus.zid))
        bus.serve(self.keys.health(self.name), lambda: self.health().to_json())
        self.setup(bus, self.keys)
        period_ns = int(self.period_s * 1e9)
        next_ns = time.monotonic_ns()  # due time of the next tick
        try:
            while not self.stop_event.is_set():
                now = time.monotonic_ns()
                late = now - next_ns
                if late > period_ns:  # started more than one period after it was due
                    self.deadline_misses += 1
                self.max_lateness_ns = max(self.max_lateness_ns, late)
                try:
                    self.tick(now)
                except Exception:  # a bad cycle must never take the service down
                    self.tick_errors += 1
                    if self.tick_errors <= 3 or self.tick_errors % 1000 == 0:
                        log.exception("%s: tick failed (%d so far)", self.name, self.tick_errors)
                self.ticks += 1
                next_ns += period_ns
                delay = next_ns - time.monotonic_ns()
                if delay < -10 * period_ns:  # fell far behind (suspended?): don't burst
                    # The next tick is more than 10 periods late: one miss, counted here
                    # because the schedule is re-based (that tick is then due "now").
                    self.deadline_misses += 1
                    self.max_lateness_ns = max(self.max_lateness_ns, -delay)
                    next_ns = time.monotonic_ns()
                elif delay > 0:
                    self.idle(delay / 1e9)
        finally:
            try:
                self.teardown()
            except Exception:
                log.exception("%s: teardown failed", self.name)

    @classmethod
    def build_parser(cls) -> argparse.ArgumentParser:
        parser = ArgumentParser(prog=f"hcbf {cls.name}", description=(cls.__doc__ or "").splitlines()[0])
        add_config_arguments(parser)
        add_log_level_argument(parser, default="INFO")
        parser.add_argument("-v", "--verbose", action="store_true", help="debug logging (same as --log-level DEBUG)")
        return parser

    @classmethod
    def main(cls, argv: Sequence[str] | None = None) -> int:
        """Command-line entry point: returns the process exit code."""
        args = cls.build_parser().parse_args(argv)
        configure_logging(getattr(args, "log_level", None) or ("DEBUG" if args.verbose else None), default="INFO",
                          name=cls.name)
        try:
            config = config_from_args(cls.config_class, args)
        except ConfigError as exc:
            print(f"hcbf {cls.name}: {exc}", file=sys.stderr)
            return 2
        if args.print_config:
            print(dump_config(config), end="")
            return 0
        try:
            return cls._serve(config)
        except Exception as exc:  # noqa: BLE001 - a missing optional extra: one line, exit 2; else re-raised
            return exit_missing_extra(exc, f"hcbf {cls.name}")

    @classmethod
    def _serve(cls, config: Any) -> int:
        stop = threading.Event()
        install_signal_handlers(stop)
        stop_with_parent()  # started by a stack: stop when it dies (shared/parent_watch.py)
        try:
            service = cls(config, stop)
        except (ValueError, OSError) as exc:  # e.g. a source option that cannot work
            print(f"hcbf {cls.name}: {exc}", file=sys.stderr)
            return 2
        try:
            with Bus(config.bus, stop_event=stop, identity=cls.identity or cls.name) as bus:
                log.info("%s: connected (cell %s, %s)", cls.name, config.bus.cell, ", ".join(config.bus.connect))
                service.run(bus)
        except BusError as exc:
            if stop.is_set():
                return 0  # stopped while waiting for the router
            print(f"hcbf {cls.name}: {exc}", file=sys.stderr)
            return 1
        log.info("%s: stopped after %d cycles", cls.name, service.ticks)
        return 0
