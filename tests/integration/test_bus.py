"""shared.bus and ``hcbf router`` against a real Python Zenoh router on 127.0.0.1.

Every router and helper process is started with a free loopback port and killed at teardown;
every Bus is closed by a ``with`` block. Waits are bounded polling loops, never long sleeps.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import threading
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
import zenoh

from shared.bus import Bus, BusError, router_config, zenoh_config
from shared.bus.config import _insert
from shared.config import BusConfig, ConfigError
from support import REPO, readline_within, wait_until


pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

CELL = "test"
ALIVE = f"hcbf/{CELL}/alive"


def bus_cfg(endpoint: str, **kw) -> BusConfig:
    return BusConfig(connect=[endpoint], cell=CELL, **kw)


def deliver(pub, latest, payload: bytes, timeout: float = 5.0):
    """Put until ``latest`` receives a new sample (subscriptions take a moment to propagate)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        before = latest.count
        pub.put(payload)
        got = latest.wait(0.05, newer_than=before)
        if got is not None:
            return got
    return None


@contextmanager
def python_process(code: str) -> Iterator[subprocess.Popen[str]]:
    """Run ``code`` in a fresh interpreter (spawned, never forked); always killed afterwards."""
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def read_line(proc: subprocess.Popen[str], timeout: float) -> str:
    """One stdout line of ``proc`` within ``timeout`` seconds."""
    line = readline_within(proc, timeout)
    if not line:
        proc.kill()
        raise AssertionError(f"no line from child in {timeout} s; stderr: {proc.stderr.read()}")
    return line.strip()


CHILD_PRELUDE = """
    import sys, threading, time
    from shared.bus import Bus, install_signal_handlers
    from shared.config import BusConfig
    cfg = BusConfig(connect=[sys.argv[1] if len(sys.argv) > 1 else "{endpoint}"], cell="test",
                    lease_ms={lease_ms})
"""


def child_code(endpoint: str, body: str, lease_ms: int = 1000) -> str:
    prelude = textwrap.dedent(CHILD_PRELUDE).format(endpoint=endpoint, lease_ms=lease_ms)
    return prelude + textwrap.dedent(body)


# ---- configuration (no network) ----------------------------------------------------------


def test_zenoh_config_keys_are_accepted_and_stored():
    cfg = zenoh_config(BusConfig(connect=["tcp/127.0.0.1:7447"], lease_ms=750, reconnect_max_ms=400))
    get = lambda key: json.loads(cfg.get_json(key))  # noqa: E731
    assert get("mode") == "client"
    assert get("connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get("listen/endpoints") == []
    assert get("connect/timeout_ms") == -1
    assert get("connect/exit_on_failure") is False
    assert get("transport/link/tx/lease") == 750
    assert get("scouting/multicast/enabled") is False
    assert get("connect/retry")["period_max_ms"] == 400

    peer = zenoh_config(BusConfig(mode="peer", connect=[], listen=["tcp/127.0.0.1:0"]))
    assert json.loads(peer.get_json("mode")) == "peer"
    assert json.loads(peer.get_json("scouting/gossip/enabled")) is True

    rcfg = router_config(["tcp/127.0.0.1:7447"])
    assert json.loads(rcfg.get_json("mode")) == "router"
    assert json.loads(rcfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(rcfg.get_json("scouting/multicast/enabled")) is False


def test_invalid_zenoh_key_raises():
    with pytest.raises(zenoh.ZError):
        zenoh.Config().insert_json5("transport/link/tx/leas", "1000")
    with pytest.raises(zenoh.ZError):  # values are JSON5 text: bare words are rejected
        zenoh.Config().insert_json5("mode", "client")
    # ...but an unknown field inside an object value is dropped silently; _insert notices
    with pytest.raises(BusError, match="not accepted"):
        _insert(zenoh.Config(), "connect/retry", {"period_max": 500})


def test_bus_validates_a_hand_built_config():
    with pytest.raises(ConfigError) as info:
        Bus(BusConfig(lease_ms=5))
    assert info.value.field == "lease_ms"


# ---- data --------------------------------------------------------------------------------


def test_put_latest_round_trip(router):
    key = f"hcbf/{CELL}/data"
    with Bus(bus_cfg(router.endpoint)) as a, Bus(bus_cfg(router.endpoint)) as b:
        assert a.routers() and b.routers()
        latest = b.latest(key)
        assert latest.get() is None and latest.count == 0 and latest.age_s() == float("inf")
        pub = a.publisher(key)
        got = deliver(pub, latest, b"first")
        assert got is not None and got.payload == b"first" and got.key == key
        assert latest.age_s() < 5.0

        # only the newest sample is kept; the counter counts every one (sent by a publisher that
        # never drops: a loaded machine may drop a best-effort burst, seen once in CI)
        before = latest.count
        burst = a.publisher(key, drop=False)
        for i in range(20):
            burst.put(f"m{i}".encode())
        assert wait_until(lambda: latest.count >= before + 20, 5), (latest.count - before, latest.payload)
        assert latest.payload == b"m19"
        assert latest.get().seq == latest.count

        # subscribe() sees every sample, in order (a BLOCK publisher never drops)
        seen: list[bytes] = []
        sub = b.subscribe(key, lambda r: seen.append(r.payload))
        reliable = a.publisher(key, drop=False)
        assert deliver(reliable, b.latest(key), b"sync") is not None
        for i in range(200):
            reliable.put(bytes([i]))
        data = lambda: [p for p in seen if p != b"sync"]  # noqa: E731
        assert wait_until(lambda: len(data()) >= 200, 5), len(data())
        assert data() == [bytes([i]) for i in range(200)]
        assert sub.count == len(seen)

        # bytearray / memoryview payloads are fine too
        other = f"{key}/views"
        view_latest = b.latest(other)
        view_pub = a.publisher(other)
        assert deliver(view_pub, view_latest, memoryview(b"view")).payload == b"view"
        assert deliver(view_pub, view_latest, bytearray(b"array")).payload == b"array"
    assert a.closed and b.closed
    pub.put(b"after close is dropped, not raised")


def test_peer_mode_through_router(router):
    key = f"hcbf/{CELL}/peer"
    peer_cfg = BusConfig(mode="peer", connect=[router.endpoint], listen=["tcp/127.0.0.1:0"], cell=CELL)
    with Bus(peer_cfg) as a, Bus(peer_cfg) as b:
        got = deliver(a.publisher(key), b.latest(key), b"p2p")
        assert got is not None and got.payload == b"p2p"


# ---- liveliness --------------------------------------------------------------------------


def test_liveliness_token_appears_and_disappears_when_process_killed(router):
    key = f"{ALIVE}/victim"
    code = child_code(
        router.endpoint,
        f"""
        with Bus(cfg) as bus:
            bus.declare_liveliness("{key}")
            print("ready", flush=True)
            time.sleep(60)
        """,
    )
    with Bus(bus_cfg(router.endpoint)) as bus, python_process(code) as child:
        assert read_line(child, 15) == "ready"
        changes: list[tuple[str, bool]] = []
        watch = bus.watch_liveliness(f"{ALIVE}/*", lambda k, alive: changes.append((k, alive)))
        assert watch.wait_for(key, True, 5)  # history: declared before we watched
        assert bus.alive_now(f"{ALIVE}/*") == {key}

        child.send_signal(signal.SIGKILL)
        t0 = time.monotonic()
        assert watch.wait_for(key, False, 2.0), "token of a killed process still alive after 2 s"
        gone_after = time.monotonic() - t0
        assert changes[-1] == (key, False)
        assert key not in watch.alive and not watch.is_alive(key)
    print(f"killed process token gone after {gone_after * 1000:.0f} ms")


def test_own_token_withdrawn_on_close(router):
    key = f"{ALIVE}/me"
    with Bus(bus_cfg(router.endpoint)) as watcher:
        watch = watcher.watch_liveliness(f"{ALIVE}/**")
        with Bus(bus_cfg(router.endpoint)) as bus:
            token = bus.declare_liveliness(key)
            assert watch.wait_for(key, True, 5)
            token.close()
            assert watch.wait_for(key, False, 5)
            bus.declare_liveliness(key)
            assert watch.wait_for(key, True, 5)
        assert watch.wait_for(key, False, 5)  # Bus.close() undeclared it
        with pytest.raises(ValueError, match="full key"):
            watcher.declare_liveliness("safety")


def test_hung_process_token_gone_after_its_lease(router):
    """SIGSTOP: the process is alive but silent; its own lease (500 ms) bounds detection."""
    key = f"{ALIVE}/hung"
    code = child_code(
        router.endpoint,
        f"""
        with Bus(cfg) as bus:
            bus.declare_liveliness("{key}")
            print("ready", flush=True)
            time.sleep(60)
        """,
        lease_ms=500,
    )
    with Bus(bus_cfg(router.endpoint)) as bus, python_process(code) as child:
        assert read_line(child, 15) == "ready"
        watch = bus.watch_liveliness(f"{ALIVE}/*")
        assert watch.wait_for(key, True, 5)
        child.send_signal(signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            assert watch.wait_for(key, False, 3.0), "hung process token alive 3 s after SIGSTOP"
            assert time.monotonic() - t0 >= 0.3  # not before (most of) its lease
        finally:
            child.send_signal(signal.SIGKILL)


# ---- router restart ----------------------------------------------------------------------


def test_clients_reconnect_after_router_restart(router_factory):
    key = f"hcbf/{CELL}/restart"
    router = router_factory(start=False)
    # router_factory kills the router at teardown, whatever happens here
    router.start()
    cfg = bus_cfg(router.endpoint, reconnect_max_ms=500)
    with Bus(cfg) as a, Bus(cfg) as b:
        latest = b.latest(key)
        pub = a.publisher(key)
        watch = b.watch_liveliness(f"{ALIVE}/*")
        a.declare_liveliness(f"{ALIVE}/a")
        assert deliver(pub, latest, b"before") is not None
        assert watch.wait_for(f"{ALIVE}/a", True, 5)

        router.kill()
        assert wait_until(lambda: not a.routers() and not b.routers(), 5)
        assert watch.wait_for(f"{ALIVE}/a", False, 5)  # the path to 'a' is gone
        count = latest.count
        pub.put(b"lost")  # dropped silently while the router is away
        assert latest.wait(0.1, newer_than=count) is None

        t0 = time.monotonic()
        router.start()
        ready_after = time.monotonic() - t0
        assert wait_until(lambda: bool(a.routers() and b.routers()), 5)
        got = deliver(pub, latest, b"after", timeout=5)
        flowing_after = time.monotonic() - t0
        assert got is not None and got.payload == b"after"
        assert watch.wait_for(f"{ALIVE}/a", True, 5)  # tokens are re-declared too
        # bounded by the router start-up plus one reconnect period (500 ms) and slack
        assert flowing_after - ready_after < 0.5 + 1.0
    print(f"router ready after {ready_after:.2f} s, data flowing after {flowing_after:.2f} s")


# ---- opening and shutdown ----------------------------------------------------------------


def test_open_waits_for_router_then_connects(router_factory):
    router = router_factory(start=False)
    opened: list[Bus] = []
    errors: list[BaseException] = []

    def open_bus() -> None:
        try:
            opened.append(Bus(bus_cfg(router.endpoint)))
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    opener = threading.Thread(target=open_bus, daemon=True)
    try:
        opener.start()
        opener.join(0.5)
        assert opener.is_alive() and not opened and not errors  # still waiting (timeout -1)
        router.start()
        opener.join(10)
        assert not errors and opened and opened[0].routers()
    finally:
        for bus in opened:
            bus.close()


def test_open_fails_after_timeout_or_when_stopped(free_port):
    endpoint = f"tcp/127.0.0.1:{free_port}"  # nobody listens here
    t0 = time.monotonic()
    with pytest.raises(BusError, match="cannot open"):
        Bus(bus_cfg(endpoint, connect_timeout_ms=300))
    assert time.monotonic() - t0 < 3

    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    with pytest.raises(BusError, match="cancelled"):
        Bus(bus_cfg(endpoint), stop_event=stop)
    assert time.monotonic() - t0 < 2


def test_close_is_idempotent_and_declarations_after_close_fail(router):
    bus = Bus(bus_cfg(router.endpoint))
    bus.latest("hcbf/test/x")
    bus.publisher("hcbf/test/x")
    bus.close()
    bus.close()
    assert bus.closed and bus.routers() == []
    with pytest.raises(BusError, match="closed"):
        bus.latest("hcbf/test/x")


def test_sigterm_exits_cleanly_with_callback_subscribers(router):
    code = child_code(
        router.endpoint,
        """
        stop = threading.Event()
        install_signal_handlers(stop)
        with Bus(cfg, stop_event=stop) as bus:
            bus.latest("hcbf/test/data")
            bus.subscribe("hcbf/test/data", lambda r: None)
            bus.watch_liveliness("hcbf/test/alive/*", lambda k, a: None)
            bus.declare_liveliness("hcbf/test/alive/svc")
            pub = bus.publisher("hcbf/test/data")
            print("ready", flush=True)
            while not stop.wait(0.01):
                pub.put(b"tick")
        print("closed", flush=True)
        """,
    )
    with Bus(bus_cfg(router.endpoint)) as bus, python_process(code) as child:
        watch = bus.watch_liveliness(f"{ALIVE}/*")
        assert read_line(child, 15) == "ready"
        assert watch.wait_for(f"{ALIVE}/svc", True, 5)
        child.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        rc = child.wait(timeout=5)
        assert rc == 0, child.stderr.read()
        assert time.monotonic() - t0 < 3
        assert read_line(child, 1) == "closed"
        assert watch.wait_for(f"{ALIVE}/svc", False, 2)


def test_sigint_while_waiting_for_router_exits(free_port):
    code = child_code(
        f"tcp/127.0.0.1:{free_port}",  # no router: Bus() waits forever unless stopped
        """
        from shared.bus import BusError
        stop = threading.Event()
        install_signal_handlers(stop)
        print("waiting", flush=True)
        try:
            Bus(cfg, stop_event=stop)
        except BusError as exc:
            print("gave up:", exc, flush=True)
            sys.exit(0)
        sys.exit(3)
        """,
    )
    with python_process(code) as child:
        assert read_line(child, 15) == "waiting"
        time.sleep(0.2)  # let it block in zenoh.open
        child.send_signal(signal.SIGINT)
        assert child.wait(timeout=5) == 0, child.stderr.read()
        assert read_line(child, 1).startswith("gave up: cancelled")


def test_forgotten_close_does_not_hang_at_exit(router):
    """Without close, zenoh's callback threads would block interpreter exit forever."""
    code = child_code(
        router.endpoint,
        """
        bus = Bus(cfg)
        bus.subscribe("hcbf/test/data", lambda r: None)
        bus.watch_liveliness("hcbf/test/alive/*")
        print("ready", flush=True)
        """,
    )
    with python_process(code) as child:
        assert read_line(child, 15) == "ready"
        assert child.wait(timeout=5) == 0, child.stderr.read()


# ---- the router command ------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_router_command_stops_cleanly(router, sig):
    with Bus(bus_cfg(router.endpoint)) as bus:
        assert bus.routers()
    assert router.stop(sig) == 0
    assert router.output[0] == f"router listening on {router.endpoint}"
    assert router.output[-1] == "router stopped"


def test_router_command_fails_when_port_taken(router, router_factory):
    second = router_factory(port=router.port, start=False)
    with pytest.raises(RuntimeError, match="exited with 1"):
        second.start()
    assert any("Address already in use" in line for line in second.output)


def test_router_status_page(router_factory, free_port):
    router = router_factory("--rest-port", str(free_port))
    with Bus(bus_cfg(router.endpoint)) as bus:
        with urllib.request.urlopen(f"http://127.0.0.1:{free_port}/status", timeout=5) as resp:
            status = json.loads(resp.read())
        assert status["mode"] == "router"
        assert status["listen"] == [router.endpoint]
        assert bus.zid in [t["zid"] for t in status["transports"]]


def test_liveliness_tokens_on_one_key_are_merged(router):
    """Two sessions declaring the SAME key are reported as one token, gone only with the last.

    This is why the bridge counts per-session instance tokens (``Keys.instance``) to enforce
    "exactly one safety service" (services/robot_bridge/gate.py); the per-session keys are
    reported one by one."""
    key = f"{ALIVE}/twin"
    with Bus(bus_cfg(router.endpoint)) as watcher, Bus(bus_cfg(router.endpoint)) as a, \
            Bus(bus_cfg(router.endpoint)) as b:
        changes: list[tuple[str, bool]] = []
        watch = watcher.watch_liveliness(f"{ALIVE}/**", lambda k, alive: changes.append((k, alive)))
        a.declare_liveliness(key)
        assert watch.wait_for(key, True, 5)
        b_token = b.declare_liveliness(key)
        b_instance = b.declare_liveliness(f"{key}/{b.zid}")
        a_instance = a.declare_liveliness(f"{key}/{a.zid}")
        assert watch.wait_for(f"{key}/{a.zid}", True, 5) and watch.wait_for(f"{key}/{b.zid}", True, 5)
        # Sync marker: both instance tokens (declared after b's twin) arrived, so b's twin would have.
        assert [c for c in changes if c[0] == key] == [(key, True)], changes
        replies = [r for r in watcher.session.liveliness().get(key, timeout=1) if r.ok is not None]
        assert len(replies) == 1, "one merged token for two sessions"
        b_token.close()
        b_instance.close()
        assert watch.wait_for(f"{key}/{b.zid}", False, 5)
        assert watch.is_alive(key), "the merged token lives on while a's declaration does"
        assert [c for c in changes if c[0] == key] == [(key, True)], changes
        a_instance.close()
