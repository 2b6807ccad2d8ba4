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
# A decision's text starts after the target and its colon (ANSI codes around both).
_TARGET = "access_control"
_HEAD_END = re.compile(r"(?:\x1b\[[0-9;]*m)*:(?:\x1b\[[0-9;]*m)* ")
# Nearly every line (one per message per direction: ~1,700/s in the stack, ~50,000/s from a
# client flooding a key it may not put) is a cached decision. Its text, from "Using cached
# result: " on, depends only on the session, the message type and the key, so it is parsed
# once (MEMO_SIZE texts) and then looked up.
_CACHED = "Using cached result: "
_CACHED_DECISION = re.compile(
    r"Using cached result: (?P<zid>[0-9a-f]{8,32}) is (?P<verdict>un)?authorized to (?P<action>.+?) "
    r"\((?P<flow>ingress|egress)\) on (?P<key>.+)"
)
MEMO_SIZE = 4096


def _message_at(line: str) -> int:
    """Where the event's own text starts (after ``...access_control: ``), or -1."""
    i = line.find(_TARGET)
    if i < 0:
        return -1
    m = _HEAD_END.match(line, i + len(_TARGET))
    return m.end() if m else -1


@dataclass(frozen=True)
class Denial:
    identity: str
    action: str
    key: str
    zid: str


_ALLOWED = Denial("", "", "", "")  # the memo's "no denial"


@dataclass
class LineParser:
    """Turns Zenoh access-control trace lines into :class:`Denial` records."""

    identities: dict[str, str] = field(default_factory=dict)  # zid -> certificate CN
    _caching: dict[str, str] = field(default_factory=dict)  # thread -> key being cached
    _memo: dict[str, Denial] = field(default_factory=dict)  # cached decision's text -> Denial or _ALLOWED

    def feed(self, line: str) -> Denial | None:
        if _TARGET not in line:
            return None
        start = _message_at(line)
        if start >= 0 and line.startswith(_CACHED, start):
            # A cached decision (the text is Zenoh's from its first character: a key, which
            # comes last, cannot make a line look cached).
            text = line[start:].rstrip()
            hit = self._memo.get(text)
            if hit is None:
                m = _CACHED_DECISION.fullmatch(text)
                if m is not None:
                    zid = m.group("zid")
                    denied = m.group("verdict") is not None and m.group("flow") == "ingress"
                    hit = Denial(self.identities.get(zid, "?"), m.group("action"), m.group("key"), zid) if denied \
                        else _ALLOWED
                    if len(self._memo) >= MEMO_SIZE:
                        self._memo.clear()
                    self._memo[text] = hit
            if hit is not None:
                # A message, not part of a cache fill: it ends any fill running on its thread.
                if self._caching:
                    m = _THREAD.search(line, 0, start)
                    self._caching.pop(m.group(1) if m else "", None)
                return None if hit is _ALLOWED else hit
        line = _ANSI.sub("", line)
        m = _THREAD.search(line)
        thread = m.group(1) if m else ""
        m = _CACHING.search(line)
        if m:
            self._caching[thread] = m.group(1)
            return None
        # Each pattern runs only on lines holding its literal text (a search costs ~10 us).
        m = _CN.search(line) if "CertCommonName(" in line else None
        if m and self.identities.get(m.group(1)) != m.group(2):
            self.identities[m.group(1)] = m.group(2)
            self._memo.clear()  # its denials name the identity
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


PIPE_BYTES = 1 << 20


def _grow_pipe(fd: int, size: int) -> int:
    """Ask for a pipe buffer of ``size`` bytes (Linux, capped by /proc/sys/fs/pipe-max-size);
    returns the size it has (0 where the platform cannot say)."""
    import fcntl

    if not hasattr(fcntl, "F_SETPIPE_SZ"):
        return 0
    try:
        return fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, min(size, 2**31 - 1))  # a C int
    except OSError:  # over the system's cap for this user: keep what it has
        try:
            return fcntl.fcntl(fd, fcntl.F_GETPIPE_SZ)
        except OSError:
            return 0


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
        # Zenoh's logger blocks (and with it the router thread logging) while the pipe is full:
        # a larger pipe (64 kB -> up to 1 MiB, ~4,000 lines) absorbs a burst the reader is slow on.
        _grow_pipe(write_fd, PIPE_BYTES)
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
                if _TARGET not in line:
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
