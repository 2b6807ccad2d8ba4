"""Certificates (bad input names the file) and the generated ACL (issue 11)."""

from __future__ import annotations

import datetime as dt
import os
import shutil

import pytest

from shared.security.acl import access_control, grants
from shared.security.certs import CertError, check_identity, expiry_warnings, init_certs, list_certs
from shared.security.identities import IDENTITIES
from shared.wire import Keys


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("c") / "certs"
    init_certs(d, cell="u", hosts=["router.lan", "10.0.0.5"])
    return d


def test_init_writes_every_identity_with_private_keys(certs):
    for identity in IDENTITIES:
        check_identity(certs, identity)
        assert os.stat(certs / f"{identity}.key").st_mode & 0o777 == 0o600
    router = next(c for c in list_certs(certs) if c.common_name == "router")
    assert set(router.sans) == {"localhost", "127.0.0.1", "::1", "router.lan", "10.0.0.5"}
    with pytest.raises(CertError, match="already exists"):
        init_certs(certs, cell="u")


def test_bad_files_name_the_file(certs, tmp_path):
    d = tmp_path / "d"
    shutil.copytree(certs, d)
    (d / "safety.key").write_bytes((d / "controller.key").read_bytes())
    with pytest.raises(CertError, match=str(d / "safety.key")) as e:
        check_identity(d, "safety")
    assert "does not match" in str(e.value)
    other = tmp_path / "other"
    init_certs(other, cell="x", identities=("safety",))
    shutil.copy2(other / "ca.pem", d / "ca.pem")
    with pytest.raises(CertError, match="CA mismatch"):
        check_identity(d, "controller")
    (d / "monitor.pem").unlink()
    with pytest.raises(CertError, match=str(d / "monitor.pem")):
        check_identity(d, "monitor")


def test_expired_and_soon_expiring(tmp_path):
    d = tmp_path / "e"
    init_certs(d, cell="u", days=10, identities=("safety",))
    files = check_identity(d, "safety")
    assert any("safety.pem" in w for w in expiry_warnings(files))
    later = dt.datetime.now(dt.timezone.utc) + dt.timedelta(days=11)
    with pytest.raises(CertError, match="expired"):
        check_identity(d, "safety", now=later)


def test_acl_table():
    k = Keys("c")
    g = grants("c", "sim")
    assert g["perception"].put == [k.body_parts, k.perception_status]
    assert g["controller"].put == [k.qdot_perf]
    assert g["safety"].put == [k.qdot_safe, k.safety_status]
    assert g["robot_bridge"].put == [k.robot_state]
    assert g["monitor"].put == [] and g["recorder"].put == []
    assert g["operator"].put == [k.robot_recover]
    assert k.qdot_safe in g["replay"].put
    for real in ("franky", "pylibfranka", "fr3", "anything"):
        assert k.qdot_safe not in grants("c", real)["replay"].put
    only_safety = [i for i, gr in g.items() if k.qdot_safe in gr.put and i not in ("router", "replay")]
    assert only_safety == ["safety"]
    acl = access_control("c", "sim", revoked=["perception"])
    assert acl["default_permission"] == "deny"
    assert "perception" not in {s["id"] for s in acl["subjects"]}
    admin = [r for r in acl["rules"] if "@/**" in r["key_exprs"]]
    assert admin and all(r["id"].startswith("operator.") for r in admin)


def test_committed_zenohd_config_is_the_generated_one():
    """deploy/zenoh-router.json5 (for the eclipse/zenoh image) = `hcbf router --print-config`."""
    import json
    from pathlib import Path

    import zenoh

    from hcbf.commands.router import zenohd_config

    path = Path(__file__).resolve().parents[2] / "deploy" / "zenoh-router.json5"
    committed = json.loads(path.read_text())
    assert committed == zenohd_config(["tls/0.0.0.0:7447"], "/run/secrets", "cell0", "sim")
    zenoh.Config.from_file(str(path))  # Zenoh accepts every key
