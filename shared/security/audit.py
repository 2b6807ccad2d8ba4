"""The router's audit trail of access-control denials: identity, action and key.

Zenoh enforces the ACL in Rust and reports decisions only as ``trace`` events of
``zenoh::net::routing::interceptor::access_control``, written by its logger to file
descriptor 1. ``AclAudit.start()`` points fd 1 at a pipe (Python's own ``sys.stdout`` keeps
the real stdout), enables exactly that target at ``trace`` and reads the lines on a thread:

* ``<zid> on Interface(..)+CertCommonName(<cn>)+...`` lines teach it which certificate a
  session id belongs to (every decision made without the cache names it);
* after ``ACL (ingress|egress): caching permissions for `K` ...`` Zenoh evaluates every
  message type for K at once: those lines are a cache being filled, not something a client
  did, and are skipped;
* any other ``is unauthorized to <action> (ingress) on <key>`` line is a denial: a client
  tried it. It is logged as ``ACL denied: identity=<cn> action=<action> key=<key>`` (first
  of each (identity, action, key), then at most once every ``repeat_s`` with the count).

Egress denials are the router withholding something from a client that did not ask for it
(e.g. a subscriber declaration it may not see) and are not logged. The line formats are
Zenoh 1.10's; ``tests/integration/test_security.py`` pins them.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["AclAudit", "Denial", "LineParser", "ACL_TARGET"]

ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
log = logging.getLogger("hcbf.acl")

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_CACHING = re.compile(r"caching permissions for `([^`]*)`")
_CN = re.compile(r"(?<![0-9a-f])([0-9a-f]{8,32}) on \S*CertCommonName\(([^)]*)\)")
_DECISION = re.compile(
    r"(?P<cached>Using cached result: )?(?<![0-9a-f])(?P<zid>[0-9a-f]{8,32})(?: on \S+)? is unauthorized to "
    r"(?P<action>.+?) \((?P<flow>ingress|egress)\) on (?P<key>.+?)\s*$"
)
_NO_SUBJECT = re.compile(r"(?<![0-9a-f])([0-9a-f]{8,32}) did not match any configured ACL subject")
# Nearly every line (one per message per direction, ~1,700/s in the stack) is a cached allow;
# those take this short path. The first "Using cached result: " of a line is Zenoh's own (a
# key comes later in the line, so a key cannot forge it).
_CACHED = "Using cached result: "
_CACHED_ALLOWED = re.compile(r"Using cached result: [0-9a-f]{8,32} is authorized to ")


@dataclass(frozen=True)
class Denial:
    identity: str
    action: str
    key: str
    zid: str


@dataclass
class LineParser:
    """Turns Zenoh access-control trace lines into :class:`Denial` records."""

    identities: dict[str, str] = field(default_factory=dict)  # zid -> certificate CN
    _caching: dict[str, str] = field(default_factory=dict)  # thread -> key being cached

    def feed(self, line: str) -> Denial | None:
        if "access_control" not in line:
            return None
        at = line.find(_CACHED)
        if at >= 0 and _CACHED_ALLOWED.match(line, at):
            # An allowed message: it only ends a cache fill running on its thread.
            if self._caching:
                m = _THREAD.search(line)
                self._caching.pop(m.group(1) if m else "", None)
            return None
        line = _ANSI.sub("", line)
        m = _THREAD.search(line)
        thread = m.group(1) if m else ""
        m = _CACHING.search(line)
        if m:
            self._caching[thread] = m.group(1)
            return None
        # Each pattern runs only on lines holding its literal text (a search costs ~10 us).
        m = _CN.search(line) if "CertCommonName(" in line else None
        if m:
            self.identities[m.group(1)] = m.group(2)
        m = _NO_SUBJECT.search(line) if " did not match any configured ACL subject" in line else None
        if m:
            return Denial("(no ACL subject)", "connect", "-", m.group(1))
        m = _DECISION.search(line) if " is unauthorized to " in line else None
        if m is None:
            if " is authorized to " in line and "Using cached" not in line:
                return None  # part of a cache computation, or an allowed direct decision
            self._caching.pop(thread, None)
            return None
        if not m.group("cached") and self._caching.get(thread) == m.group("key"):
            return None  # filling the cache for this key, not a message
        self._caching.pop(thread, None)
        if m.group("flow") != "ingress":
            return None
        zid = m.group("zid")
        return Denial(self.identities.get(zid, "?"), m.group("action"), m.group("key"), zid)


def acl_message(action: str) -> str:
    """Zenoh's log wording ("Declare/Undeclare Subscriber", "Liveliness Token") as the ACL
    config's message name (``declare_subscriber``, ``liveliness_token``)."""
    s = action.lower().replace("declare/undeclare ", "declare ")
    if "liveliness token" in s:
        return "liveliness_token"
    return s.strip().replace(" ", "_")


class AclAudit:
    """Capture Zenoh's ACL decisions in this process and log each denial (see module doc)."""

    def __init__(self, repeat_s: float = 5.0, on_denial: Callable[[Denial], None] | None = None) -> None:
        self.repeat_s = repeat_s
        self.on_denial = on_denial
        self.counts: dict[tuple[str, str, str], int] = {}
        self._last_log: dict[tuple[str, str, str], tuple[float, int]] = {}
        self._parser = LineParser()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        """Redirect fd 1 (Zenoh's log output) into the parser. Call before ``zenoh.open``."""
        import zenoh

        read_fd, write_fd = os.pipe()
        real_stdout = os.dup(1)
        sys.stdout.flush()
        os.dup2(write_fd, 1)
        os.close(write_fd)
        sys.stdout = os.fdopen(real_stdout, "w", buffering=1)
        self._out = sys.stdout
        directive = f"{ACL_TARGET}=trace"
        base = os.environ.get("RUST_LOG", "warn")
        os.environ["RUST_LOG"] = f"{base},{directive}"
        zenoh.init_log_from_env_or("warn")
        self._thread = threading.Thread(target=self._read, args=(read_fd,), name="hcbf-acl-audit", daemon=True)
        self._thread.start()

    def _read(self, fd: int) -> None:
        with os.fdopen(fd, "r", errors="replace", buffering=1 << 16) as stream:
            for line in stream:
                if "access_control" not in line:
                    # Any other Zenoh log line goes where it would have gone.
                    self._out.write(line)
                    continue
                denial = self._parser.feed(line)
                if denial is not None:
                    self.record(denial)

    def record(self, denial: Denial) -> None:
        triple = (denial.identity, denial.action, denial.key)
        now = time.monotonic()
        with self._lock:
            n = self.counts[triple] = self.counts.get(triple, 0) + 1
            last = self._last_log.get(triple)
            if last is not None and now - last[0] < self.repeat_s:
                return
            since = n - (last[1] if last else 0)
            self._last_log[triple] = (now, n)
        more = f" ({since} since the last report, {n} in all)" if last else ""
        log.warning("ACL denied: identity=%s action=%s key=%s zid=%s%s",
                    denial.identity, acl_message(denial.action), denial.key, denial.zid, more)
        if self.on_denial is not None:
            self.on_denial(denial)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return {f"{i} {a} {k}": n for (i, a, k), n in self.counts.items()}
