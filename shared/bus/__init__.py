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

Key expressions are built elsewhere (``shared.wire.keys``); this package only takes strings.

One concept per module, the public names re-exported here:

* ``config``: ``zenoh_config`` (a session's ``zenoh.Config``: endpoints, lease, mTLS, QoS)
  and ``router_config`` (a router's, with the access control list);
* ``handles``: what a bus hands out (``Publisher``, ``LatestValue``, ``Subscription``,
  ``Token``, ``Queryable``, ``LivelinessWatch``), the subscriber bound ``Gate`` and
  ``Received``;
* ``session``: ``Bus``, opening a session that a stop event can cancel, the process hooks;
* ``signals``: ``install_signal_handlers``;
* ``router``: ``run_router`` and its HTTP status page;
* ``errors``: ``BusError``.

Rules this package enforces or documents (behaviour of zenoh-python 1.x):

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

from .config import router_config, zenoh_config
from .errors import BusError
from .handles import DropKind, Gate, LatestValue, LivelinessWatch, Publisher, Queryable, Received, Subscription, Token
from .router import run_router
from .session import Bus
from .signals import install_signal_handlers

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
