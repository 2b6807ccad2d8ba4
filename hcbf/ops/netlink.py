"""One network namespace linked to the root namespace by a veth pair, for ``hcbf chaos`` link cuts.

::

    root namespace  hcx<id>r 10.213.<n>.1/30  <== veth ==>  hcx<id>s 10.213.<n>.2/30  hcbf-chaos-<id>

The router listens on ``10.213.<n>.1`` (a root-namespace address, so the services there reach it
locally); the safety service runs inside the namespace and reaches the router only over the
veth pair. ``cut()`` sets the root end down (both ends lose carrier: packets stop, nothing is
reset), ``restore()`` sets it up again. Nothing is routed beyond the pair. Root only;
:func:`unavailable` says why not otherwise (the fault kind is then skipped, with that note).
"""

from __future__ import annotations

import os
import shutil
import subprocess

PREFIX = "hcbf-chaos-"


def _ip(*argv: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(["ip", *argv], capture_output=True, text=True, timeout=10)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(argv)} failed: {proc.stderr.strip()}")
    return proc


def unavailable() -> str | None:
    """Why a namespace cannot be made here (a note for the report), or None."""
    if shutil.which("ip") is None:
        return "no 'ip' command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    return None


class NetnsLink:
    """The namespace + veth pair above; a context manager that always deletes both."""

    def __init__(self, run_id: int | None = None) -> None:
        rid = os.getpid() if run_id is None else run_id
        self.ns = f"{PREFIX}{rid}"
        n = rid % 250 + 1
        self.root_if, self.ns_if = f"hcx{rid % 100000}r", f"hcx{rid % 100000}s"
        self.root_ip, self.ns_ip = f"10.213.{n}.1", f"10.213.{n}.2"
        self.cut_now = False

    @property
    def exec_prefix(self) -> list[str]:
        return ["ip", "netns", "exec", self.ns]

    def create(self) -> NetnsLink:
        self.delete()  # a leftover of a run that died with this pid
        _ip("netns", "add", self.ns)
        try:
            _ip("link", "add", self.root_if, "type", "veth", "peer", "name", self.ns_if)
            _ip("link", "set", self.ns_if, "netns", self.ns)
            _ip("addr", "add", f"{self.root_ip}/30", "dev", self.root_if)
            _ip("link", "set", self.root_if, "up")
            _ip("-n", self.ns, "addr", "add", f"{self.ns_ip}/30", "dev", self.ns_if)
            _ip("-n", self.ns, "link", "set", self.ns_if, "up")
            _ip("-n", self.ns, "link", "set", "lo", "up")
        except Exception:
            self.delete()
            raise
        return self

    def cut(self) -> None:
        _ip("link", "set", self.root_if, "down")
        self.cut_now = True

    def restore(self) -> None:
        _ip("link", "set", self.root_if, "up")
        self.cut_now = False

    def delete(self) -> None:
        _ip("link", "del", self.root_if, check=False)  # removes both ends
        _ip("netns", "del", self.ns, check=False)

    def __enter__(self) -> NetnsLink:
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.delete()
