"""The secure bus (issue 11): mTLS identities, the router's ACL and its audit, rotation, revocation.

Every test starts its own router (``hcbf router --certs``) on a free loopback port and closes
every session it opens; nothing here asserts on time.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from shared.bus import Bus, BusError
from shared.config import BusConfig
from shared.security.certs import init_certs, issue, revoke
from shared.wire import JointVelocityCommand, Keys, decode, encode
from shared.wire.vectors import example_messages
from support import client, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
CELL = "test"
K = Keys(CELL)


def _bus(router, certs, identity: str, timeout_ms: int = 10_000) -> Bus:
    return client(router.endpoint, CELL, certs=str(certs), identity=identity, connect_timeout_ms=timeout_ms)


@pytest.fixture
def secure_router(router_factory, cell_certs):
    return router_factory("--certs", str(cell_certs), "--cell", CELL)


def _command(seq: int = 0) -> bytes:
    import dataclasses

    from shared.wire.messages import make_header

    msg = example_messages()["qdot_safe"]
    return encode(dataclasses.replace(msg, header=make_header(seq)))


def _collect(bus: Bus, key: str) -> list[bytes]:
    got: list[bytes] = []
    bus.subscribe(key, lambda r: got.append(r.payload))
    return got


def test_client_without_certificate_cannot_connect(secure_router, tmp_path):
    # No certificate at all: a plain TCP client to the TLS port, and a TLS client without mTLS.
    plain = BusConfig(connect=[secure_router.endpoint.replace("tls/", "tcp/")], cell=CELL, connect_timeout_ms=1500)
    with pytest.raises(BusError):
        Bus(plain)
    import json

    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("client"))
    cfg.insert_json5("connect/endpoints", json.dumps([secure_router.endpoint]))
    cfg.insert_json5("connect/timeout_ms", "1500")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with pytest.raises(BusError):
        Bus(BusConfig(), zconfig=cfg)
    # A certificate from another CA (another cell's) is refused by the router's mTLS.
    other = tmp_path / "other"
    init_certs(other, cell="other", identities=("safety",))
    with pytest.raises(BusError):
        _bus(secure_router, other, "safety", timeout_ms=1500)


def test_perception_cannot_put_qdot_safe_nor_declare_safety_token(secure_router, cell_certs):
    with _bus(secure_router, cell_certs, "robot_bridge") as bridge, \
            _bus(secure_router, cell_certs, "perception") as rogue, \
            _bus(secure_router, cell_certs, "safety") as safety:
        got = _collect(bridge, K.qdot_safe)
        seen: list[tuple[str, bool]] = []
        bridge.watch_liveliness(K.liveliness_all, lambda key, alive: seen.append((key, alive)))
        time.sleep(0.5)  # declarations propagate through the router
        rogue_pub = rogue.publisher(K.qdot_safe)
        for i in range(50):
            rogue_pub.put(_command(1000 + i))
            rogue.put(K.qdot_safe, _command(2000 + i))
        rogue.subscribe(K.qdot_safe, lambda r: None)  # perception may not read commands either
        instances: list[tuple[str, bool]] = []
        bridge.watch_liveliness(K.instances("safety"), lambda key, alive: instances.append((key, alive)))
        rogue.declare_liveliness(K.liveliness("safety"))
        rogue.declare_liveliness(K.instance("safety", rogue.zid))  # what the bridge counts
        rogue.declare_liveliness(K.liveliness("perception"))  # its own token is allowed
        # The real safety's command is a sync marker: once it arrives, the rogue's (sent
        # earlier on an equally fast path) would have arrived too.
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            safety.put(K.qdot_safe, _command(7))
            time.sleep(0.05)
        wait_until(lambda: K.liveliness("perception") in {k for k, a in seen if a}, 10, step=0.02)
        seqs = {decode(p, JointVelocityCommand).header.seq for p in got}
        assert seqs == {7}, f"bridge received commands not from safety: {sorted(seqs)}"
        assert (K.liveliness("perception"), True) in seen
        assert K.liveliness("safety") not in bridge.alive_now(K.liveliness_all)
        assert all(key != K.liveliness("safety") for key, _ in seen)
        # the real safety's instance token is seen; the rogue's never
        safety.declare_liveliness(K.instance("safety", safety.zid))
        wait_until(lambda: (K.instance("safety", safety.zid), True) in instances, 10, step=0.02)
        assert (K.instance("safety", safety.zid), True) in instances
        assert all(key != K.instance("safety", rogue.zid) for key, _ in instances)
    # The router's audit names the identity, the action and the key. (Whether the rogue puts
    # reach the router at all depends on the client's write-side filtering: the ACL hides the
    # bridge's subscriber from perception. Declarations always reach it.)
    want = f"identity=perception action=declare_subscriber key={K.qdot_safe}"
    wait_until(lambda: any(want in line for line in secure_router.output), 10, step=0.05)
    assert any(want in line for line in secure_router.output), [l for l in secure_router.output if "ACL" in l]
    assert any(f"identity=perception action=liveliness_token key={K.liveliness('safety')}" in line
               for line in secure_router.output), secure_router.output[-20:]


def test_admin_space_is_closed_to_all_but_operator(secure_router, cell_certs):
    with _bus(secure_router, cell_certs, "operator") as op, _bus(secure_router, cell_certs, "monitor") as mon:
        router_zid = op.routers()[0]
        op_keys = [str(r.ok.key_expr) for r in op.session.get(f"@/{router_zid}/**", timeout=2) if r.ok]
        mon_keys = [str(r.ok.key_expr) for r in mon.session.get(f"@/{router_zid}/**", timeout=2) if r.ok]
    assert op_keys, "operator must see the router's admin space"
    assert mon_keys == []


def test_bad_certificate_is_a_startup_error_naming_the_file(tmp_path, secure_router):
    certs = tmp_path / "c"
    shutil.copytree(secure_router_certs(secure_router), certs)
    (certs / "controller.key").unlink()
    proc = subprocess.run(
        [sys.executable, "-m", "services.controller", "--set", f"bus.certs={certs}",
         "--set", f'bus.connect=["{secure_router.endpoint}"]', "--set", f"bus.cell={CELL}"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode != 0
    assert str(certs / "controller.key") in proc.stderr, proc.stderr
    # A TLS endpoint without certificates, or certificates with a TCP endpoint: refused too.
    proc = subprocess.run(
        [sys.executable, "-m", "services.controller", "--set", f'bus.connect=["{secure_router.endpoint}"]',
         "--print-config"], capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2 and "certs" in proc.stderr


def secure_router_certs(router) -> str:
    return router.extra_args[router.extra_args.index("--certs") + 1]


def test_rotation_and_revocation(router_factory, tmp_path):
    certs = tmp_path / "certs"
    init_certs(certs, cell=CELL)
    router = router_factory("--certs", str(certs), "--cell", CELL)
    with _bus(router, certs, "safety") as bridge:
        got = _collect(bridge, K.body_parts)
        payload = encode(example_messages()["body_parts"])
        old_cert = (certs / "perception.pem").read_bytes()
        # Rotation: a new key + certificate for perception alone; a new session uses it.
        issue(certs, "perception", cell=CELL)
        assert (certs / "perception.pem").read_bytes() != old_cert
        with _bus(router, certs, "perception") as perception:
            deadline = time.monotonic() + 10
            while not got and time.monotonic() < deadline:
                perception.put(K.body_parts, payload)
                time.sleep(0.05)
        assert got, "the rotated perception certificate must work without restarting anything else"
    # Revocation: the identity is removed; after a router restart it is granted nothing.
    keep = tmp_path / "stolen"
    keep.mkdir()
    for name in ("ca.pem", "perception.pem", "perception.key"):
        shutil.copy2(certs / name, keep / name)
    revoke(certs, "perception")
    assert not (certs / "perception.pem").exists()
    router.stop()
    router.start()
    with _bus(router, certs, "safety") as bridge, _bus(router, keep, "perception") as stolen:
        got = _collect(bridge, K.body_parts)
        seen: list[str] = []
        bridge.watch_liveliness(K.liveliness_all, lambda key, alive: seen.append(key))
        time.sleep(0.5)
        stolen.declare_liveliness(K.liveliness("perception"))
        for _ in range(20):
            stolen.put(K.body_parts, payload)
            time.sleep(0.02)
        time.sleep(0.5)
        assert got == []
        assert seen == []


def test_flood_is_counted_and_no_command_lost(secure_router, cell_certs):
    """2 kHz of body parts (plus 100 kB payloads) from perception while safety sends 300
    numbered commands at 250 Hz: the flood is dropped and counted, every command arrives."""
    from shared.service import BadMessages, Inbox
    from shared.wire import BodyParts

    with _bus(secure_router, cell_certs, "safety") as sub_bus, \
            _bus(secure_router, cell_certs, "perception") as flooder, \
            _bus(secure_router, cell_certs, "safety") as safety:
        bad = BadMessages("test")
        parts = Inbox(sub_bus, K.body_parts, BodyParts, "body_parts", bad)
        with _bus(secure_router, cell_certs, "robot_bridge") as bridge:
            seqs: list[int] = []
            bridge.subscribe(K.qdot_safe, lambda r: seqs.append(decode(r.payload, JointVelocityCommand).header.seq))
            time.sleep(0.5)
            stop = threading.Event()
            payload = encode(example_messages()["body_parts"])
            oversize = b"\x80" * 100_000

            def flood() -> None:
                pub = flooder.publisher(K.body_parts)
                n = 0
                while not stop.is_set():
                    for _ in range(10):
                        pub.put(payload)
                    n += 1
                    if n % 10 == 0:
                        pub.put(oversize)
                    time.sleep(0.005)

            thread = threading.Thread(target=flood, daemon=True)
            thread.start()
            try:
                out = safety.publisher(K.qdot_safe)
                for i in range(300):
                    out.put(_command(i))
                    time.sleep(0.004)  # 250 Hz
            finally:
                stop.set()
                thread.join(5)
            wait_until(lambda: len(seqs) >= 300, 10, step=0.05)
        assert sorted(seqs) == list(range(300)), f"lost commands: {sorted(set(range(300)) - set(seqs))[:10]}"
        assert parts.gate.rate_limited > 0 and parts.gate.oversize > 0
        assert bad.count("body_parts.dropped") == parts.gate.dropped
        assert parts.poll() is not None and np.isfinite(parts.poll().message.positions).all()
