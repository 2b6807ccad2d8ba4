"""Stop when the process that started this one dies (the stack's router and services).

``hcbf.stack.Stack`` starts each process in its own session, so that a terminal's Ctrl-C
reaches the stack's parent only, which then stops them in order (the bridge brakes the arm to
rest before it exits). If that parent dies without stopping them - SIGKILL, a SIGTERM to a
command that does not handle it (``timeout 300 hcbf bench pipeline``), a crash - they would run on
with nobody to stop them: seen on the development machine, a forgotten stack holding both cores
for minutes and silently slowing every later measurement; on a robot cell, a safety service and
a bridge nobody supervises.

So the parent passes its pid in ``HCBF_PARENT_PID`` and :func:`stop_with_parent`, called by the
child after its signal handlers are installed, asks Linux to send it SIGTERM when its parent
dies (``prctl(PR_SET_PDEATHSIG)``). That is the child's ordinary stop signal, so it stops the
way a Ctrl-C of ``hcbf up`` would stop it. If the parent is already gone when the child gets
there, the child sends itself that signal.

Linux delivers the signal when the *thread* that started the child exits, not only the whole
process: start a stack from a thread that outlives it (the main thread, in every caller here).
Elsewhere than on Linux this does nothing (and says so in the log).
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
from collections.abc import Mapping

log = logging.getLogger(__name__)

#: The environment variable that carries the parent's pid.
ENV = "HCBF_PARENT_PID"
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def child_env(env: Mapping[str, str]) -> dict[str, str]:
    """``env`` plus this process as the parent to stop with."""
    return {**env, ENV: str(os.getpid())}


def stop_with_parent(env: Mapping[str, str] | None = None) -> bool:
    """Get SIGTERM when the parent named in ``HCBF_PARENT_PID`` dies; True if armed.

    Without the variable (a process started by hand, or by systemd or docker, which supervise
    it themselves) nothing changes."""
    raw = (os.environ if env is None else env).get(ENV)
    if not raw:
        return False
    try:
        parent = int(raw)
    except ValueError:
        log.warning("%s=%r is not a pid: not watching the parent", ENV, raw)
        return False
    if not sys.platform.startswith("linux"):
        log.info("not on Linux: this process does not stop with its parent (pid %d)", parent)
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        log.warning("prctl(PR_SET_PDEATHSIG) failed (errno %d): not watching the parent", ctypes.get_errno())
        return False
    if os.getppid() != parent:  # the parent died before the prctl: nobody will signal us
        log.warning("the parent (pid %d) is gone: stopping", parent)
        os.kill(os.getpid(), signal.SIGTERM)
    return True
