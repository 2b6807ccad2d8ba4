"""The ``zenoh.Config`` of a session (from a :class:`~shared.config.BusConfig`) and of a router.

Both start from the same base (an optional JSON5 file), the same common settings (no multicast
scouting, lease, reconnection back-off) and, with certificates, the same mTLS settings; a
session adds its QoS overrides, a router its access control list.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from typing import Any

import zenoh

from shared.config import BusConfig

from .errors import BusError

__all__ = ["router_config", "zenoh_config"]

log = logging.getLogger(__name__)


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
