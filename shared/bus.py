"""Open a Zenoh session from a :class:`~shared.config.BusConfig`, with clean shutdown.

Every hcbf service talks to the others through one :class:`Bus`::

    stop = threading.Event()
    install_signal_handlers(stop)                 # SIGINT / SIGTERM set ``stop``
    with Bus(cfg.bus, stop_event=stop) as bus:    # waits for the router, but not past ``stop``
        bus.declare_liveliness(keys.liveliness("safety"))
        state = bus.latest(keys.robot_state)      # newest sample only
        out = bus.publisher(keys.qdot_safe)
        while not stop.is_set():
            ...
            out.put(payload)
    # leaving the ``with`` undeclares everything, then closes the session

Key expressions are built elsewhere (``shared.wire.keys``); this module only takes strings.

Rules this module enforces or documents (behaviour of zenoh-python 1.x):

* Close the bus (context manager or ``finally``). A process whose callback subscriber is
  still declared hangs at interpreter exit -- zenoh runs Python callbacks on non-daemon
  threads that only end when the subscriber is undeclared, and ``atexit`` handlers run too
  late. As a safety net every open bus is also closed from ``threading._register_atexit``
  (which runs before those threads are joined), but do not rely on it.
* Never ``os.fork()`` after a session is open: the child hangs. Use
  ``multiprocessing.get_context("spawn")`` or ``subprocess`` (fork+exec is fine). A warning
  is emitted if a plain fork happens while a bus is open.
* Payloads are ``bytes``. A put while the router is away is dropped silently; clients
  reconnect by themselves (bounded by ``BusConfig.reconnect_max_ms``).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
import warnings
import weakref
from collections.abc import Callable, Iterable, Sequence
from enum import StrEnum
from typing import Any, NamedTuple

import zenoh

from shared.config import BusConfig

__all__ = [
    "Bus",
    "BusError",
    "DropKind",
    "Gate",
    "LatestValue",
    "LivelinessWatch",
    "Publisher",
    "Queryable",
    "Received",
    "Subscription",
    "Token",
    "install_signal_handlers",
    "router_config",
    "run_router",
    "zenoh_config",
]

log = logging.getLogger(__name__)


class BusError(RuntimeError):
    """The session could not be opened (no router within the timeout, cancelled, bad config)."""


# --------------------------------------------------------------------------------------------
# Zenoh configuration


def _insert(cfg: zenoh.Config, key: str, value: Any) -> None:
    """Insert ``value`` at ``key`` and check that Zenoh kept it.

    ``insert_json5`` raises on an unknown *key*, but silently drops unknown fields inside an
    object value (e.g. ``connect/retry = {"period_max": 1}``), so read it back.
    """
    cfg.insert_json5(key, json.dumps(value))
    stored = json.loads(cfg.get_json(key))
    if isinstance(value, dict):
        stored = {k: stored.get(k) for k in value}
    if stored != value and not (isinstance(value, (int, float)) and stored == float(value)):
        raise BusError(f"zenoh config {key}={value!r} was not accepted (stored {stored!r})")


def _common(cfg: zenoh.Config, lease_ms: int, reconnect_max_ms: int) -> None:
    # No multicast scouting: processes must find each other only through the configured
    # endpoints (tests on one machine must never join another test's network by accident).
    _insert(cfg, "scouting/multicast/enabled", False)
    _insert(cfg, "transport/link/tx/lease", int(lease_ms))
    init = min(100, int(reconnect_max_ms))
    _insert(
        cfg,
        "connect/retry",
        {"period_init_ms": init, "period_max_ms": int(reconnect_max_ms), "period_increase_factor": 2},
    )


def _base(path: str) -> zenoh.Config:
    """An empty config, or the JSON5 file ``path`` (``BusConfig.zenoh_config``)."""
    if not path:
        return zenoh.Config()
    if not os.path.isfile(path):
        raise BusError(f"zenoh config file {path}: not found")
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        raise BusError(f"zenoh config file {path}: {exc}") from exc


def _tls(cfg: zenoh.Config, certs: str, identity: str, *, listen: bool, connect: bool) -> None:
    """mTLS with ``identity``'s certificate; raises ``BusError`` naming a bad file."""
    from shared.security.certs import CertError, check_identity, expiry_warnings

    try:
        files = check_identity(certs, identity)
        for line in expiry_warnings(files):
            log.warning("%s", line)
    except CertError as exc:
        raise BusError(f"certificate problem for identity {identity!r}: {exc}") from exc
    _insert(cfg, "transport/link/tls/root_ca_certificate", str(files.ca))
    _insert(cfg, "transport/link/tls/enable_mtls", True)
    # A certificate that expires while connected closes the link (the peer must rotate).
    _insert(cfg, "transport/link/tls/close_link_on_expiration", True)
    if listen:
        _insert(cfg, "transport/link/tls/listen_certificate", str(files.cert))
        _insert(cfg, "transport/link/tls/listen_private_key", str(files.key))
    if connect:
        _insert(cfg, "transport/link/tls/connect_certificate", str(files.cert))
        _insert(cfg, "transport/link/tls/connect_private_key", str(files.key))


def _qos(cfg: zenoh.Config, bus: BusConfig) -> None:
    # Zenoh's qos/publication overrides the QoS of matching publishers from configuration.
    root = f"hcbf/{bus.cell}/"
    rules = []
    express = set(bus.express)
    for key in bus.realtime:
        rules.append({"key_exprs": [root + key], "config": {"priority": "real_time", "express": key in express}})
    for key in sorted(express - set(bus.realtime)):
        rules.append({"key_exprs": [root + key], "config": {"express": True}})
    if rules:
        cfg.insert_json5("qos/publication", json.dumps(rules))


def zenoh_config(bus: BusConfig, identity: str = "") -> zenoh.Config:
    """The ``zenoh.Config`` for a client or peer described by ``bus``.

    ``identity`` is the program's own identity, used when ``bus.identity`` is empty; with
    ``bus.certs`` set one of them is required (the certificate the session presents).
    """
    cfg = _base(bus.zenoh_config)
    _insert(cfg, "mode", bus.mode)
    _insert(cfg, "connect/endpoints", list(bus.connect))
    _insert(cfg, "listen/endpoints", list(bus.listen))
    # -1 waits for the router forever; exit_on_failure=false keeps trying instead of failing.
    _insert(cfg, "connect/timeout_ms", int(bus.connect_timeout_ms))
    _insert(cfg, "connect/exit_on_failure", False)
    if bus.mode == "peer":
        # Peers learn about each other through the router (gossip), never by multicast.
        _insert(cfg, "scouting/gossip/enabled", True)
    _common(cfg, bus.lease_ms, bus.reconnect_max_ms)
    if bus.certs:
        who = bus.identity or identity
        if not who:
            raise BusError("certs is set but no identity: set bus.identity (e.g. monitor)")
        _tls(cfg, bus.certs, who, listen=bool(bus.listen), connect=bool(bus.connect))
    _qos(cfg, bus)
    return cfg


def router_config(
    listen: Sequence[str],
    connect: Sequence[str] = (),
    lease_ms: int = 1000,
    reconnect_max_ms: int = 1000,
    *,
    certs: str = "",
    access_control: dict | None = None,
    base: str = "",
) -> zenoh.Config:
    """The ``zenoh.Config`` for a Python router listening on ``listen``.

    With ``certs`` it listens on TLS only, requires client certificates of the same CA (mTLS)
    and, with ``access_control`` (``shared.security.acl.access_control``), enforces that ACL.
    The admin space is on (read only) so that ``operator`` -- the only identity the ACL lets
    query ``@/**`` -- can inspect the router.
    """
    if not listen:
        raise ValueError("a router needs at least one listen endpoint")
    for endpoint in [*listen, *connect]:
        secure = endpoint.partition("/")[0] in ("tls", "quic")
        if certs and not secure:
            raise BusError(f"router endpoint {endpoint!r} is not TLS but certificates are given")
        if not certs and secure:
            raise BusError(f"router endpoint {endpoint!r} needs certificates (--certs DIR)")
    if access_control is not None and not certs:
        raise BusError("an access control list needs certificates: identities are certificate names")
    cfg = _base(base)
    _insert(cfg, "mode", "router")
    _insert(cfg, "listen/endpoints", list(listen))
    _insert(cfg, "listen/exit_on_failure", True)  # port taken -> fail loudly
    _insert(cfg, "connect/endpoints", list(connect))
    _insert(cfg, "connect/timeout_ms", 0)  # other routers: keep trying in the background
    _insert(cfg, "connect/exit_on_failure", False)
    _common(cfg, lease_ms, reconnect_max_ms)
    if certs:
        _tls(cfg, certs, "router", listen=True, connect=True)
    if access_control is not None:
        cfg.insert_json5("access_control", json.dumps(access_control))
        _insert(cfg, "adminspace", {"enabled": True, "permissions": {"read": True, "write": False}})
    return cfg


# --------------------------------------------------------------------------------------------
# Handles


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
    thread is ended by ``close()`` (see the module notes on exit hangs).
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


# --------------------------------------------------------------------------------------------
# The bus

_OPEN: weakref.WeakSet[Bus] = weakref.WeakSet()
_HOOKS_LOCK = threading.Lock()
_HOOKS_INSTALLED = False


def _close_all_open() -> None:
    for bus in list(_OPEN):
        try:
            bus.close()
        except Exception:  # pragma: no cover - best effort at exit
            pass


def _warn_fork() -> None:
    if len(_OPEN):
        warnings.warn(
            "os.fork() with an open zenoh session: the child will hang. "
            "Use the 'spawn' multiprocessing start method or subprocess.",
            RuntimeWarning,
            stacklevel=2,
        )


def _install_process_hooks() -> None:
    global _HOOKS_INSTALLED
    with _HOOKS_LOCK:
        if _HOOKS_INSTALLED:
            return
        _HOOKS_INSTALLED = True
    register = getattr(threading, "_register_atexit", None)
    if register is not None:
        try:
            register(_close_all_open)
        except RuntimeError:  # interpreter already shutting down
            pass
    if hasattr(os, "register_at_fork"):
        os.register_at_fork(before=_warn_fork)


def _open_session(cfg: zenoh.Config, stop_event: threading.Event | None, what: str) -> Any:
    """``zenoh.open`` that gives up when ``stop_event`` is set.

    A client with ``connect/timeout_ms=-1`` blocks inside ``zenoh.open`` until a router
    answers; Python signal handlers cannot run in the meantime. With a stop event the open
    runs in a daemon thread while this thread keeps servicing signals.
    """
    if stop_event is None:
        try:
            return zenoh.open(cfg)
        except zenoh.ZError as exc:
            raise BusError(f"cannot open zenoh session ({what}): {exc}") from exc

    result: dict[str, Any] = {}
    lock = threading.Lock()

    def opener() -> None:
        try:
            session = zenoh.open(cfg)
        except BaseException as exc:  # noqa: BLE001 - reported to the caller
            with lock:
                result["error"] = exc
            return
        with lock:
            abandoned = result.get("abandoned", False)
            if not abandoned:
                result["session"] = session
        if abandoned:  # the caller gave up meanwhile: nobody else will close it
            session.close()

    thread = threading.Thread(target=opener, name="hcbf-bus-open", daemon=True)
    thread.start()
    while True:
        thread.join(0.05)
        with lock:
            if "session" in result or "error" in result:
                break
            if stop_event.is_set() or not thread.is_alive():
                result["abandoned"] = True
                raise BusError(f"cancelled while waiting to connect ({what})")
    if "error" in result:
        exc = result["error"]
        raise BusError(f"cannot open zenoh session ({what}): {exc}") from exc
    return result["session"]


class Bus:
    """A Zenoh session opened from a :class:`BusConfig`; a context manager.

    ``Bus(cfg)`` blocks until connected (``cfg.connect_timeout_ms``; -1 = forever). Pass
    ``stop_event`` so that SIGINT/SIGTERM (see :func:`install_signal_handlers`) can abort that
    wait: ``BusError`` is raised then.

    Every publisher, subscriber, token and watch created here is undeclared by
    :meth:`close`, which then closes the session. ``close`` is idempotent and may be called
    from any thread, including a signal handler.
    """

    def __init__(
        self,
        config: BusConfig | None = None,
        *,
        stop_event: threading.Event | None = None,
        zconfig: zenoh.Config | None = None,
        identity: str = "",
    ):
        self.config = config if config is not None else BusConfig()
        if zconfig is None:
            self.config.validate()  # ConfigError for a BusConfig built by hand
        self._lock = threading.RLock()
        self._entities: list[_Entity] = []
        self._closed = False
        what = f"{self.config.mode} -> {', '.join(self.config.connect) or '(no endpoints)'}"
        self.identity = self.config.identity or identity
        if self.config.certs:
            what += f" as {self.identity or '?'} (mTLS, {self.config.certs})"
        zcfg = zconfig if zconfig is not None else zenoh_config(self.config, identity)
        _install_process_hooks()
        self._session = _open_session(zcfg, stop_event, what)
        _OPEN.add(self)

    # -- context manager -----------------------------------------------------------------

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- introspection -------------------------------------------------------------------

    @property
    def session(self) -> Any:
        """The underlying ``zenoh.Session`` (escape hatch; prefer the methods below)."""
        return self._session

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def zid(self) -> str:
        return str(self._session.zid())

    def routers(self) -> list[str]:
        """Zenoh ids of the routers this session is currently connected to."""
        if self._closed:
            return []
        return [str(z) for z in self._session.info.routers_zid()]

    def peers(self) -> list[str]:
        if self._closed:
            return []
        return [str(z) for z in self._session.info.peers_zid()]

    def connected(self) -> bool:
        """True when connected to at least one router (or, for peers, another peer)."""
        return bool(self.routers() or self.peers())

    def wait_connected(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not self.connected():
            if time.monotonic() >= deadline or self._closed:
                return False
            time.sleep(0.01)
        return True

    # -- declarations --------------------------------------------------------------------

    def _register(self, entity: _Entity, declare: Callable[[], Any]) -> Any:
        with self._lock:
            if self._closed:
                raise BusError("bus is closed")
            entity._zobj = declare()
            if self._closed:  # closed meanwhile (signal handler on this thread)
                entity.close()
                raise BusError("bus is closed")
            self._entities.append(entity)
        return entity

    def publisher(self, key: str, *, express: bool = False, drop: bool = True) -> Publisher:
        """A publisher for ``key``.

        ``drop`` (congestion control DROP, the default) never blocks the caller on a slow or
        stalled link: right for periodic streams where only the newest value matters. Use
        ``drop=False`` (BLOCK) when every sample must arrive (logs, evaluation records).
        ``express=True`` sends each message on its own without batching: ~0.1 ms lower
        latency here, but with DROP a burst of more than ~2 back-to-back puts then loses
        messages (the transmit queue holds 2 batches), so it is off by default.
        """
        cc = zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
        pub = Publisher(None, key)
        return self._register(
            pub,
            lambda: self._session.declare_publisher(key, express=express, congestion_control=cc),
        )

    def put(self, key: str, payload: bytes) -> None:
        """One-off put without declaring a publisher."""
        if not self._closed:
            self._session.put(key, payload)

    def latest(self, key: str, gate: Gate | None = None) -> LatestValue:
        """Subscribe to ``key`` keeping only the newest sample (``gate``: size/rate bound)."""
        lv = LatestValue(key, gate)
        return self._register(lv, lambda: self._session.declare_subscriber(key, lv._on_sample))

    def subscribe(self, key: str, callback: Callable[[Received], Any], gate: Gate | None = None) -> Subscription:
        """Call ``callback(Received)`` for every sample on ``key`` (on a zenoh thread;
        exceptions are logged, not raised). ``gate`` drops oversize / flooding samples first."""
        sub = Subscription(key, callback, gate)
        return self._register(sub, lambda: self._session.declare_subscriber(key, sub._on_sample))

    def serve(self, key: str, reply: Callable[[], bytes]) -> Queryable:
        """Answer queries on ``key`` with ``reply()`` (called on a zenoh thread)."""
        q = Queryable(key, reply)
        return self._register(q, lambda: self._session.declare_queryable(key, q._on_query))

    def query(self, key_expr: str, timeout: float = 1.0) -> dict[str, bytes]:
        """One-shot query: ``{key: payload}`` of the replies to ``key_expr`` within ``timeout``."""
        if self._closed:
            return {}
        out = {}
        for reply in self._session.get(key_expr, timeout=timeout):
            if reply.ok is not None:
                out[str(reply.ok.key_expr)] = reply.ok.payload.to_bytes()
        return out

    def declare_liveliness(self, key: str) -> Token:
        """Declare a liveliness token at ``key`` (e.g. ``Keys(cell).liveliness("safety")``).

        It disappears for everyone when this bus closes, the process dies, or -- for a hung
        process -- after ``lease_ms``.
        """
        if "/" not in key:
            raise ValueError(
                f"declare_liveliness takes a full key such as Keys(cell).liveliness(service) "
                f"(hcbf/<cell>/alive/<service>), got {key!r}"
            )
        tok = Token(None, key)
        return self._register(tok, lambda: self._session.liveliness().declare_token(key))

    def watch_liveliness(
        self,
        key_expr: str,
        on_change: Callable[[str, bool], Any] | None = None,
        *,
        history: bool = True,
    ) -> LivelinessWatch:
        """Follow liveliness tokens matching ``key_expr``.

        E.g. ``Keys(cell).liveliness_all`` (``hcbf/<cell>/alive/*``).

        ``on_change(key, alive)`` runs on a zenoh thread. With ``history`` the tokens already
        alive are reported at once.
        """
        watch = LivelinessWatch(key_expr, on_change)
        return self._register(
            watch,
            lambda: self._session.liveliness().declare_subscriber(
                key_expr, watch._on_sample, history=history
            ),
        )

    def alive_now(self, key_expr: str, timeout: float = 1.0) -> set[str]:
        """One-shot query: keys of the liveliness tokens matching ``key_expr`` right now."""
        if self._closed:
            return set()
        replies = self._session.liveliness().get(key_expr, timeout=timeout)
        keys = set()
        for reply in replies:
            if reply.ok is not None:
                keys.add(str(reply.ok.key_expr))
        return keys

    # -- shutdown ------------------------------------------------------------------------

    def close(self) -> None:
        """Undeclare everything declared here (newest first), then close the session."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            entities, self._entities = self._entities[::-1], []
        for entity in entities:
            entity.close()
        try:
            self._session.close()
        except Exception:  # pragma: no cover - already closed
            log.debug("session close failed", exc_info=True)
        _OPEN.discard(self)


# --------------------------------------------------------------------------------------------
# Signals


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


# --------------------------------------------------------------------------------------------
# Router


def _status_server(session: Any, listen: Sequence[str], port: int, host: str) -> Any:
    """A tiny read-only HTTP status endpoint (the zenohd REST plugin is not in the wheel)."""
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    started = time.time()

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server API
            if self.path.rstrip("/") not in ("", "/status", "/health"):
                self.send_error(404)
                return
            try:
                info = session.info
                body = {
                    "zid": str(session.zid()),
                    "mode": "router",
                    "listen": list(listen),
                    "uptime_s": round(time.time() - started, 3),
                    "routers": [str(z) for z in info.routers_zid()],
                    "peers": [str(z) for z in info.peers_zid()],
                    "transports": [
                        {"zid": str(t.zid), "whatami": str(t.whatami)} for t in info.transports()
                    ],
                }
            except Exception as exc:  # session closing
                self.send_error(503, str(exc))
                return
            data = json.dumps(body).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, *_args: Any) -> None:
            pass

    server = ThreadingHTTPServer((host, port), Handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, name="hcbf-router-rest", daemon=True).start()
    return server


def run_router(
    listen: Sequence[str],
    stop_event: threading.Event,
    ready_callback: Callable[[list[str]], Any] | None = None,
    *,
    connect: Sequence[str] = (),
    lease_ms: int = 1000,
    rest_port: int | None = None,
    rest_host: str = "127.0.0.1",
    certs: str = "",
    access_control: dict | None = None,
    base: str = "",
) -> None:
    """Run a Zenoh router (a Python session in ``router`` mode) until ``stop_event`` is set.

    ``ready_callback(listen)`` is called once the router accepts connections. Raises
    :class:`BusError` if it cannot listen (e.g. the port is taken).
    """
    cfg = router_config(
        list(listen), list(connect), lease_ms=lease_ms, certs=certs, access_control=access_control, base=base
    )
    session = _open_session(cfg, None, f"router on {', '.join(listen)}")
    server = None
    try:
        if rest_port is not None:
            server = _status_server(session, listen, rest_port, rest_host)
        if ready_callback is not None:
            ready_callback(list(listen))
        while not stop_event.wait(0.2):
            pass
    finally:
        if server is not None:
            server.shutdown()
            server.server_close()
        session.close()
