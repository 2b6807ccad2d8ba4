"""Shared fixtures: a free loopback port and a Zenoh router subprocess (always killed)."""

from __future__ import annotations

import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LOOPBACK = "127.0.0.1"  # tests never use any other address


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


@pytest.fixture
def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return _free_port()


@pytest.fixture(scope="session", autouse=True)
def state_dir(tmp_path_factory: pytest.TempPathFactory):
    """One state directory for the whole session: ``hcbf up`` / ``Stack`` create their
    certificates there once (``$XDG_STATE_HOME/hcbf/certs``), never in the real home."""
    import os

    path = tmp_path_factory.mktemp("state")
    old = os.environ.get("XDG_STATE_HOME")
    os.environ["XDG_STATE_HOME"] = str(path)
    try:
        yield path
    finally:
        if old is None:
            os.environ.pop("XDG_STATE_HOME", None)
        else:
            os.environ["XDG_STATE_HOME"] = old


@pytest.fixture(scope="session")
def cell_certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A certificate directory (CA + every identity) created once per test session."""
    from shared.security.certs import init_certs

    path = tmp_path_factory.mktemp("certs") / "certs"
    init_certs(path, cell="test")
    return path


class RouterProcess:
    """``python -m hcbf.cli router`` on ``tcp/127.0.0.1:<port>``; restartable on the same port.

    With ``--certs DIR`` among the extra arguments it listens on ``tls/`` (mTLS + ACL)."""

    def __init__(self, port: int, *extra_args: str):
        self.port = port
        proto = "tls" if "--certs" in extra_args else "tcp"
        self.endpoint = f"{proto}/{LOOPBACK}:{port}"
        self.extra_args = list(extra_args)
        self.proc: subprocess.Popen[str] | None = None
        self.output: list[str] = []
        self._lines: queue.Queue[str | None] = queue.Queue()

    def start(self, timeout: float = 15.0) -> RouterProcess:
        assert self.proc is None or self.proc.poll() is not None, "router already running"
        self._lines = queue.Queue()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hcbf.cli", "router", "--listen", self.endpoint, *self.extra_args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,  # a Ctrl-C of pytest does not reach it; we kill it by pid
        )
        threading.Thread(target=self._pump, args=(self.proc, self._lines), daemon=True).start()
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                self.kill()
                raise RuntimeError(f"router not ready in {timeout} s: {self.output}") from None
            if line is None:
                raise RuntimeError(f"router exited with {self.proc.wait()}: {self.output}")
            if line.startswith("router listening on"):
                return self

    def _pump(self, proc: subprocess.Popen[str], lines: queue.Queue[str | None]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.output.append(line.rstrip())
            lines.put(line)
        lines.put(None)

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL (a crash): clients see the transport close at once."""
        if self.running:
            self.proc.kill()
        if self.proc is not None:
            self.proc.wait(timeout=10)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        """Ask the router to stop; returns its exit code (killed if it does not stop)."""
        assert self.proc is not None
        if self.running:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise

    def close(self) -> None:
        try:
            self.kill()
        finally:
            if self.proc is not None and self.proc.stdout is not None:
                self.proc.stdout.close()


@pytest.fixture
def router(free_port: int):
    """A running router on a free loopback port; killed at teardown whatever happened."""
    proc = RouterProcess(free_port)
    try:
        yield proc.start()
    finally:
        proc.close()


@pytest.fixture
def router_factory():
    """Start routers with extra CLI arguments: ``router_factory("--rest-port", "18000")``."""
    started: list[RouterProcess] = []

    def make(*extra_args: str, port: int | None = None, start: bool = True) -> RouterProcess:
        proc = RouterProcess(port or _free_port(), *extra_args)
        started.append(proc)
        return proc.start() if start else proc

    try:
        yield make
    finally:
        for proc in started:
            proc.close()

