"""A Zenoh router run from Python (there is no ``zenohd`` on PyPI), with an HTTP status page."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from .config import router_config
from .session import _open_session

__all__ = ["run_router"]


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
