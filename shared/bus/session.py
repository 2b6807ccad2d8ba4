"""The :class:`Bus`: one open Zenoh session, the handles declared on it, a clean close.

Also what every open session needs from the process: at interpreter exit every open bus is
closed, a fork with an open bus warns (see the rules in :mod:`shared.bus`), and
:func:`_open_session` opens a session in a way a stop event can cancel (the router uses it too).
"""

from __future__ import annotations

import logging
import os
import threading
import time
import warnings
import weakref
from collections.abc import Callable
from typing import Any

import zenoh

from shared.config import BusConfig

from .config import zenoh_config
from .errors import BusError
from .handles import (
    Gate,
    LatestValue,
    LivelinessWatch,
    Publisher,
    Queryable,
    Received,
    Subscription,
    Token,
    _Entity,
)

__all__ = ["Bus"]

log = logging.getLogger(__name__)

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
