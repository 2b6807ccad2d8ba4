"""Network namespaces as separate "hosts" for the separate-hosts tests (root only).

One test run builds, with ``Topology``::

      hcbf-r-<id>  router       10.199.X.1 ─┐
      hcbf-p-<id>  perception   10.199.X.2 ─┤
      hcbf-s-<id>  safety       10.199.X.3 ─┼── br0 in hcbf-sw-<id> (a Linux bridge: the switch)
      hcbf-b-<id>  robot_bridge 10.199.X.4 ─┤
      hcbf-o-<id>  observer     10.199.X.10─┘

Each host namespace has ``lo`` and ``eth0``, one end of a veth pair whose other end
(``port-<role>``) is a port of ``br0`` in the switch namespace. The /24 exists only inside
these namespaces: nothing is routed to or from the machine's own network (no default route,
no link to the root namespace), so the processes can reach each other and nothing else.
``<id>`` is the pid of the test process, so parallel runs never share a name, and
:func:`cleanup_stale` removes what a run that died without its finalizer left behind.

Processes are started with ``ip netns exec <ns> ...`` (:class:`NsProcess`, own session, own
log file, the whole process group killed at the end). A Zenoh session must be opened inside
the namespace, so the test watches the bus through a subprocess: ``python netns.py observe``
(:func:`observe`) prints one JSON object per line on stdout.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

REPO = Path(__file__).resolve().parents[2]
PREFIX = "hcbf"
#: role letter -> what runs there (the letter is part of the namespace name).
ROLES = {"r": "router", "p": "perception", "s": "safety", "b": "robot_bridge", "o": "observer"}
HOST_NUMBER = {"r": 1, "p": 2, "s": 3, "b": 4, "o": 10}
NAME_RE = re.compile(rf"^{PREFIX}-(sw|probe|{'|'.join(ROLES)})-(\d+)$")
IFNAME = "eth0"
BRIDGE = "br0"


class NetnsError(RuntimeError):
    pass


def sh(*argv: str, check: bool = True, timeout: float = 10.0) -> subprocess.CompletedProcess[str]:
    """Run one command (no shell); NetnsError with its stderr when ``check`` and it fails."""
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise NetnsError(f"{' '.join(argv)} failed ({proc.returncode}): {proc.stderr.strip() or proc.stdout.strip()}")
    return proc


def unavailable() -> str | None:
    """Why namespaces cannot be used here (a skip reason), or None when they can."""
    if shutil.which("ip") is None:
        return "the 'ip' command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"{PREFIX}-probe-{os.getpid()}"
    try:
        proc = sh("ip", "netns", "add", probe, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"'ip netns add' failed: {exc}"
    if proc.returncode != 0:
        return f"'ip netns add' is not permitted here: {proc.stderr.strip()}"
    sh("ip", "netns", "del", probe, check=False)
    return None


def list_namespaces() -> list[str]:
    out = sh("ip", "netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def ns_pids(ns: str) -> list[int]:
    out = sh("ip", "netns", "pids", ns, check=False).stdout
    return [int(tok) for tok in out.split() if tok.isdigit()]


def kill_pids(pids: Sequence[int], grace_s: float = 3.0) -> None:
    """SIGTERM these pids, then SIGKILL what is left after ``grace_s``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        alive = []
        for pid in pids:
            try:
                os.kill(pid, sig)
                alive.append(pid)
            except ProcessLookupError:
                pass
        if not alive:
            return
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(_exists(p) for p in alive):
            time.sleep(0.05)
        pids = [p for p in alive if _exists(p)]


def _exists(pid: int) -> bool:
    """True while ``pid`` runs (a zombie waiting to be reaped counts as gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return _state(pid) not in ("Z", "")


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return ""


def _run_alive(run_id: str) -> bool:
    """Whether the test process that owns ``run_id`` (its pid) still runs."""
    pid = int(run_id)
    if pid == os.getpid():
        return True
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return b"python" in cmdline or b"pytest" in cmdline


def delete_namespace(ns: str) -> None:
    """Kill whatever still runs in ``ns`` (processes a run started there), then delete it."""
    kill_pids(ns_pids(ns))
    sh("ip", "netns", "del", ns, check=False)


def cleanup_stale() -> list[str]:
    """Delete ``hcbf-<role>-<id>`` namespaces whose test process is gone; returns their names."""
    removed = []
    for ns in list_namespaces():
        m = NAME_RE.match(ns)
        if m and not _run_alive(m.group(2)):
            delete_namespace(ns)
            removed.append(ns)
    return removed


@dataclass
class Host:
    role: str  # letter of ROLES
    ns: str
    ip: str
    port: str  # switch-side veth


class Topology:
    """A switch namespace with a Linux bridge and one namespace ("host") per role."""

    def __init__(self, run_id: str | None = None, roles: Sequence[str] = tuple(ROLES), subnet: int | None = None):
        self.run_id = str(os.getpid() if run_id is None else run_id)
        # Each run has its own switch, so the /24 could be the same every time; varying the
        # third octet only makes logs of different runs easier to tell apart.
        self.subnet = (int(self.run_id) % 200) + 20 if subnet is None else subnet
        self.switch = f"{PREFIX}-sw-{self.run_id}"
        self.hosts = {
            r: Host(r, f"{PREFIX}-{r}-{self.run_id}", f"10.199.{self.subnet}.{HOST_NUMBER[r]}", f"port-{r}")
            for r in roles
        }
        self.created: list[str] = []

    def __getitem__(self, role: str) -> Host:
        return self.hosts[role]

    def _ns_add(self, ns: str) -> None:
        sh("ip", "netns", "add", ns)
        self.created.append(ns)
        sh("ip", "-n", ns, "link", "set", "lo", "up")
        # IPv4 only: no IPv6 router solicitations / DAD chatter on the test links.
        sh("ip", "netns", "exec", ns, "sysctl", "-qw", "net.ipv6.conf.all.disable_ipv6=1",
           "net.ipv6.conf.default.disable_ipv6=1", check=False)

    def create(self) -> "Topology":
        try:
            self._ns_add(self.switch)
            sh("ip", "-n", self.switch, "link", "add", BRIDGE, "type", "bridge", "stp_state", "0")
            sh("ip", "-n", self.switch, "link", "set", BRIDGE, "up")
            for host in self.hosts.values():
                self._ns_add(host.ns)
                sh("ip", "-n", self.switch, "link", "add", host.port, "type", "veth",
                   "peer", "name", IFNAME, "netns", host.ns)
                sh("ip", "-n", self.switch, "link", "set", host.port, "master", BRIDGE)
                sh("ip", "-n", self.switch, "link", "set", host.port, "up")
                sh("ip", "-n", host.ns, "addr", "add", f"{host.ip}/24", "dev", IFNAME)
                sh("ip", "-n", host.ns, "link", "set", IFNAME, "up")
        except BaseException:
            self.destroy()
            raise
        return self

    def destroy(self) -> None:
        """Delete every namespace created here (hosts first, the switch last)."""
        for ns in reversed(self.created):
            delete_namespace(ns)
        self.created.clear()

    def __enter__(self) -> "Topology":
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.destroy()

    # -- links ---------------------------------------------------------------------------
    def set_link(self, role: str, up: bool, side: str = "host") -> None:
        """Bring the host's link up/down: ``side="host"`` its ``eth0`` (the host's interface),
        ``"switch"`` the switch port (the cable pulled at the switch)."""
        host = self.hosts[role]
        ns, dev = (host.ns, IFNAME) if side == "host" else (self.switch, host.port)
        sh("ip", "-n", ns, "link", "set", dev, "up" if up else "down")

    def exec_argv(self, role: str, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.hosts[role].ns, *argv]

    def established_peers(self, role: str, port: int) -> set[str]:
        """Remote addresses of the TCP connections established to ``port`` in ``role``'s host."""
        out = sh("ip", "netns", "exec", self.hosts[role].ns, "ss", "-Htn", "state", "established",
                 f"( sport = :{port} )", check=False).stdout
        peers = set()
        for line in out.splitlines():
            fields = line.split()
            if len(fields) >= 4:
                peers.add(fields[-1].rsplit(":", 1)[0])
        return peers


def namespace_of(pid: int) -> str:
    """``ip netns identify``: the name of the namespace ``pid`` runs in ("" for none)."""
    return sh("ip", "netns", "identify", str(pid), check=False).stdout.strip()


class NsProcess:
    """One process inside a namespace: own session (process group) and log file."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path, env: dict[str, str] | None = None,
                 stdout_pipe: bool = False):
        self.name = name
        self.argv = list(argv)
        self.log_path = Path(log_path)
        self.env = env
        self.stdout_pipe = stdout_pipe
        self.proc: subprocess.Popen | None = None

    def start(self) -> "NsProcess":
        log = open(self.log_path, "wb")
        try:
            self.proc = subprocess.Popen(
                self.argv, cwd=REPO, env=self.env, stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE if self.stdout_pipe else log,
                stderr=log if self.stdout_pipe else subprocess.STDOUT,
                start_new_session=True,  # own process group: killpg reaches what `ip netns exec` runs
            )
        finally:
            log.close()
        return self

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 8.0) -> int | None:
        """SIGTERM the process group, SIGKILL it after ``timeout``; returns the exit code."""
        if self.proc is None:
            return None
        pgid = self.proc.pid
        if self.proc.poll() is None:
            _killpg(pgid, signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        _killpg(pgid, signal.SIGKILL)  # whatever is left in the group
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            pass
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode

    def tail(self, lines: int = 25) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return f"--- {self.name} ({self.log_path}) ---\n" + "\n".join(text.splitlines()[-lines:])


def _killpg(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


# ------------------------------------------------------------------------------------------
# The observer: a read-only bus client in its own namespace, JSON lines on stdout.


class Feed:
    """Reads an observer's JSON lines in a thread; events are kept in order with their kind."""

    def __init__(self, proc: NsProcess):
        self.proc = proc
        self._lock = threading.Lock()
        self.events: list[dict[str, Any]] = []
        self.last: dict[str, dict[str, Any]] = {}
        self.ready = threading.Event()
        self._thread = threading.Thread(target=self._pump, name="observer-feed", daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        assert self.proc.proc is not None and self.proc.proc.stdout is not None
        for raw in self.proc.proc.stdout:
            try:
                ev = json.loads(raw)
            except ValueError:
                continue
            with self._lock:
                self.events.append(ev)
                self.last[ev["k"]] = ev
            if ev["k"] == "ready":
                self.ready.set()

    def latest(self, kind: str) -> dict[str, Any] | None:
        with self._lock:
            return self.last.get(kind)

    def since(self, kind: str, t: float) -> list[dict[str, Any]]:
        with self._lock:
            return [e for e in self.events if e["k"] == kind and e["t"] >= t]

    def wait_for(self, predicate: Callable[[], Any], timeout: float, what: str, context: Callable[[], str] = str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            if not self.proc.alive:
                raise AssertionError(f"observer exited while waiting for {what}\n{self.proc.tail()}")
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{context()}")


def observe(connect: str, cell: str, counts_every_s: float = 0.25) -> int:
    """Print the bus as JSON lines until SIGTERM.

    ``{"k": "s", ...}`` every RobotState (max |dq|, mode, command age, tracking error against
    the newest qdot_perf's ``p_des``), ``{"k": "st", ...}`` every SafetyStatus, ``{"k": "c",
    "n": {key: count}}`` every ``counts_every_s``. ``t`` is ``time.monotonic()`` at arrival:
    CLOCK_MONOTONIC is the same in every network namespace, so it compares with the test's.
    """
    sys.path.insert(0, str(REPO))
    import numpy as np

    from shared.bus import Bus, install_signal_handlers
    from shared.config import BusConfig
    from shared.wire import JointVelocityCommand, Keys, RobotState, SafetyStatus, WireError, decode

    stop = threading.Event()
    install_signal_handlers(stop)
    out_lock = threading.Lock()
    counts: dict[str, int] = {}
    p_des: list[Any] = [None]
    keys = Keys(cell)

    def emit(obj: dict[str, Any]) -> None:
        line = json.dumps(obj, separators=(",", ":"))
        with out_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    def count(name: str) -> None:
        with out_lock:
            counts[name] = counts.get(name, 0) + 1

    def on_state(rec: Any) -> None:
        t = time.monotonic()
        count("robot_state")
        try:
            msg = decode(rec.payload, RobotState)
        except WireError:
            return
        pd = p_des[0]
        err = None if pd is None else float(np.linalg.norm(msg.ee_position - pd))
        emit({"k": "s", "t": t, "seq": msg.header.seq, "dq": float(np.abs(msg.dq).max()), "m": msg.mode,
              "age": float(msg.command_age_s), "err": err})

    def on_status(rec: Any) -> None:
        t = time.monotonic()
        count("safety_status")
        try:
            msg = decode(rec.payload, SafetyStatus)
        except WireError:
            return
        emit({"k": "st", "t": t, "status": msg.status, "reason": msg.stop_reason, "stale": msg.stale})

    def on_perf(rec: Any) -> None:
        count("qdot_perf")
        try:
            p_des[0] = decode(rec.payload, JointVelocityCommand).p_des
        except WireError:
            pass

    cfg = BusConfig(connect=[connect], cell=cell, connect_timeout_ms=-1)
    with Bus(cfg, stop_event=stop) as bus:
        bus.subscribe(keys.robot_state, on_state)
        bus.subscribe(keys.safety_status, on_status)
        bus.subscribe(keys.qdot_perf, on_perf)
        bus.subscribe(keys.qdot_safe, lambda rec: count("qdot_safe"))
        bus.subscribe(keys.body_parts, lambda rec: count("body_parts"))
        emit({"k": "ready", "t": time.monotonic(), "zid": bus.zid})
        while not stop.wait(counts_every_s):
            with out_lock:
                snapshot = dict(counts)
            emit({"k": "c", "t": time.monotonic(), "n": snapshot, "routers": len(bus.routers())})
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("observe", help="print the bus of one cell as JSON lines")
    p.add_argument("--connect", required=True)
    p.add_argument("--cell", required=True)
    p.add_argument("--every", type=float, default=0.25)
    sub.add_parser("cleanup", help="delete stale hcbf-* namespaces of finished runs")
    args = parser.parse_args(argv)
    if args.cmd == "observe":
        return observe(args.connect, args.cell, args.every)
    for ns in cleanup_stale():
        print(f"deleted {ns}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
