"""shared.parent_watch: a stack's process stops when the process that started it dies."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from shared.parent_watch import ENV, child_env, stop_with_parent

REPO = Path(__file__).resolve().parents[2]
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")

# The child: the services' way of stopping (SIGTERM -> a clean stop), then the watch.
CHILD = textwrap.dedent("""
    import signal, sys, time
    from pathlib import Path
    from shared.parent_watch import stop_with_parent
    out = Path(sys.argv[1])
    def stopped(*_):
        out.write_text("stopped")
        sys.exit(0)
    signal.signal(signal.SIGTERM, stopped)
    armed = stop_with_parent()
    out.write_text(f"armed {armed}")
    time.sleep(60)
    out.write_text("not stopped")
""")

# The parent: starts the child as hcbf.stack does (its own session, the parent's pid in the
# environment), then waits to be killed.
PARENT = textwrap.dedent("""
    import os, subprocess, sys, time
    from shared.parent_watch import child_env
    child = subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]], env=child_env(os.environ),
                             start_new_session=True)
    print(child.pid, flush=True)
    time.sleep(60)
""")


def _wait_for(path: Path, predicate, timeout: float = 20.0) -> str:
    deadline = time.monotonic() + timeout
    text = ""
    while time.monotonic() < deadline:
        text = path.read_text() if path.exists() else ""
        if predicate(text):
            return text
        time.sleep(0.05)
    return text


@linux_only
@pytest.mark.timeout(60)
def test_the_child_stops_when_its_parent_is_killed(tmp_path: Path) -> None:
    out = tmp_path / "child.txt"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    parent = subprocess.Popen([sys.executable, "-c", PARENT, CHILD, str(out)], stdout=subprocess.PIPE, text=True,
                              env=env, cwd=REPO)
    child_pid = None
    try:
        child_pid = int(parent.stdout.readline())
        assert _wait_for(out, lambda t: t.startswith("armed")) == "armed True"
        parent.kill()  # SIGKILL: the parent runs no clean-up of its own
        parent.wait(10)
        assert _wait_for(out, lambda t: t == "stopped") == "stopped"
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                os.kill(child_pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the child outlived its parent")
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(10)
        if child_pid is not None:
            try:
                os.kill(child_pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


@linux_only
@pytest.mark.timeout(60)
def test_a_child_whose_parent_is_already_gone_stops_at_once(tmp_path: Path) -> None:
    out = tmp_path / "child.txt"
    # Its parent is this test, not the pid it is given: as if that parent had died first.
    env = {**os.environ, "PYTHONPATH": str(REPO), ENV: str(os.getpid() + 4_000_000)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(out)], env=env, cwd=REPO)
    try:
        assert child.wait(30) == 0
        assert out.read_text() == "stopped"
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)


def test_without_the_variable_nothing_changes(caplog) -> None:
    assert stop_with_parent({}) is False
    assert stop_with_parent({ENV: ""}) is False
    assert stop_with_parent({ENV: "not-a-pid"}) is False
    assert "not a pid" in caplog.text
    assert child_env({"A": "1"}) == {"A": "1", ENV: str(os.getpid())}


def test_the_stack_hands_its_pid_to_its_processes() -> None:
    from hcbf.stack import Stack

    stack = Stack("hard", cell="bench", insecure=True)
    try:
        assert stack.env[ENV] == str(os.getpid())
    finally:
        stack.stop()
