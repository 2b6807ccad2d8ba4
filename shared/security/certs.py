"""A cell's certificate authority and one certificate per identity (mutual TLS on the bus).

``init_certs(DIR, cell=...)`` writes::

    DIR/ca.pem  DIR/ca.key                      the cell CA (ECDSA P-256, self-signed)
    DIR/<identity>.pem  DIR/<identity>.key      one per identity of ``IDENTITIES`` (CN = identity)

Key files are created with mode 0600. The router certificate's SANs are ``localhost``,
``127.0.0.1``, ``::1`` and every ``hosts`` entry (DNS name or IP address), because clients
verify the router's name (Zenoh ``verify_name_on_connect``). Identity certificates are client
and server certificates of the same CA: the router's ACL matches their common name.

``check_identity(DIR, identity)`` is what every session runs before opening: it raises
:class:`CertError` naming the file when a file is missing or unreadable, a certificate has
expired (or is not valid yet), the key does not match the certificate, or the certificate was
not issued by ``DIR/ca.pem``. Nothing opens half-secured.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from shared.security.identities import IDENTITIES, ROUTER

__all__ = [
    "CertError",
    "CertInfo",
    "IdentityFiles",
    "check_identity",
    "expiry_warnings",
    "init_certs",
    "list_certs",
    "router_sans",
]

#: A certificate expiring within this many days is named at start-up.
SOON_DAYS = 30
DEFAULT_DAYS = 365


class CertError(ValueError):
    """A certificate problem; ``path`` is the file concerned."""

    def __init__(self, path: str | os.PathLike, message: str):
        self.path = str(path)
        super().__init__(f"{self.path}: {message}")


@dataclass(frozen=True)
class IdentityFiles:
    """The three files a session of one identity needs."""

    ca: Path
    cert: Path
    key: Path

    @classmethod
    def of(cls, directory: str | os.PathLike, identity: str) -> IdentityFiles:
        d = Path(directory)
        return cls(d / "ca.pem", d / f"{identity}.pem", d / f"{identity}.key")


@dataclass(frozen=True)
class CertInfo:
    """One certificate as ``hcbf certs show`` lists it."""

    path: Path
    common_name: str
    not_after: dt.datetime
    sans: tuple[str, ...]
    is_ca: bool

    def days_left(self, now: dt.datetime | None = None) -> float:
        now = now or dt.datetime.now(dt.timezone.utc)
        return (self.not_after - now).total_seconds() / 86400.0


def _now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def router_sans(hosts: Iterable[str] = ()) -> list[str]:
    """The router certificate's subject alternative names (wave2: localhost, loopbacks, hosts)."""
    out: list[str] = []
    for name in ("localhost", "127.0.0.1", "::1", *hosts):
        if name and name not in out:
            out.append(name)
    return out


def _san(name: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(name))
    except ValueError:
        return x509.DNSName(name)


def _write(path: Path, data: bytes, private: bool) -> None:
    # Create with the final mode: a key must never exist world-readable, even briefly.
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _name(cn: str, cell: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "hcbf"),
            x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, f"cell {cell}"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _load_ca(directory: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert = _load_cert(directory / "ca.pem")
    key = _load_key(directory / "ca.key")
    return cert, key


def issue(
    directory: str | os.PathLike,
    identity: str,
    *,
    cell: str,
    hosts: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
    now: dt.datetime | None = None,
) -> Path:
    """(Re)issue ``identity``'s certificate and a fresh key from ``DIR/ca.key``: rotation."""
    d = Path(directory)
    ca_cert, ca_key = _load_ca(d)
    now = now or _now()
    key = ec.generate_private_key(ec.SECP256R1())
    sans = router_sans(hosts) if identity == ROUTER else [identity]
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(identity, cell))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))  # small clock skew between hosts
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=True, key_cert_sign=False, crl_sign=False,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        # Every identity may be a TLS client (to the router) and a server (peer links).
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH]),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName([_san(s) for s in sans]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    cert = builder.sign(ca_key, hashes.SHA256())
    _write(d / f"{identity}.key", _key_pem(key), private=True)
    _write(d / f"{identity}.pem", cert.public_bytes(serialization.Encoding.PEM), private=False)
    return d / f"{identity}.pem"


def init_certs(
    directory: str | os.PathLike,
    *,
    cell: str = "cell0",
    hosts: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
    identities: Sequence[str] = IDENTITIES,
    force: bool = False,
    now: dt.datetime | None = None,
) -> list[Path]:
    """Create the CA and every identity's certificate in ``directory``; returns the files.

    Refuses (``CertError``) to overwrite an existing CA unless ``force``: a new CA invalidates
    every certificate already deployed.
    """
    if days < 1:
        raise ValueError(f"--days must be >= 1, got {days}")
    for h in hosts:
        if not h or any(c.isspace() for c in h):
            raise ValueError(f"--host must be a DNS name or an IP address, got {h!r}")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    if (d / "ca.pem").exists() and not force:
        raise CertError(d / "ca.pem", "a CA already exists here (use --force to replace it and every certificate)")
    now = now or _now()
    ca_key = ec.generate_private_key(ec.SECP256R1())
    # The CA outlives its certificates a little so that a rotation does not need a new CA.
    ca = (
        x509.CertificateBuilder()
        .subject_name(_name(f"hcbf {cell} CA", cell))
        .issuer_name(_name(f"hcbf {cell} CA", cell))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days + 30))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False, content_commitment=False, key_encipherment=False,
                data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    _write(d / "ca.key", _key_pem(ca_key), private=True)
    _write(d / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), private=False)
    out = [d / "ca.pem"]
    for identity in identities:
        out.append(issue(d, identity, cell=cell, hosts=hosts, days=days, now=now))
    return out


def _load_cert(path: Path) -> x509.Certificate:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CertError(path, "certificate file is missing (create it with `hcbf certs init`)") from None
    except OSError as exc:
        raise CertError(path, f"cannot read certificate: {exc.strerror or exc}") from None
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError as exc:
        raise CertError(path, f"not a PEM certificate: {exc}") from None


def _load_key(path: Path) -> ec.EllipticCurvePrivateKey:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CertError(path, "private key file is missing (create it with `hcbf certs init`)") from None
    except OSError as exc:
        raise CertError(path, f"cannot read private key: {exc.strerror or exc}") from None
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as exc:
        raise CertError(path, f"not an unencrypted PEM private key: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertError(path, f"expected an ECDSA key, got {type(key).__name__}")
    return key


def _check_validity(cert: x509.Certificate, path: Path, now: dt.datetime) -> None:
    if now > cert.not_valid_after_utc:
        raise CertError(path, f"certificate expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    if now < cert.not_valid_before_utc:
        raise CertError(path, f"certificate is not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC")


def common_name(cert: x509.Certificate) -> str:
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


def check_identity(
    directory: str | os.PathLike, identity: str, now: dt.datetime | None = None
) -> IdentityFiles:
    """Check ``identity``'s files in ``directory`` before a session uses them.

    Raises :class:`CertError` naming the offending file; returns the paths on success.
    """
    files = IdentityFiles.of(directory, identity)
    now = now or _now()
    ca = _load_cert(files.ca)
    _check_validity(ca, files.ca, now)
    cert = _load_cert(files.cert)
    _check_validity(cert, files.cert, now)
    key = _load_key(files.key)
    mode = stat.S_IMODE(files.key.stat().st_mode)
    if mode & 0o077:
        raise CertError(files.key, f"private key is readable by others (mode {mode:04o}); chmod 600 it")
    pub = cert.public_key()
    if not isinstance(pub, ec.EllipticCurvePublicKey) or pub.public_numbers() != key.public_key().public_numbers():
        raise CertError(files.key, f"private key does not match the certificate {files.cert}")
    if cert.issuer != ca.subject:
        raise CertError(files.cert, f"certificate was not issued by the CA {files.ca} (CA mismatch)")
    ca_pub = ca.public_key()
    try:
        assert isinstance(ca_pub, ec.EllipticCurvePublicKey)
        ca_pub.verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
    except (InvalidSignature, AssertionError):
        raise CertError(files.cert, f"certificate signature does not verify with the CA {files.ca} (CA mismatch)") from None
    cn = common_name(cert)
    if cn != identity:
        raise CertError(files.cert, f"certificate common name is {cn!r}, expected identity {identity!r}")
    return files


def list_certs(directory: str | os.PathLike) -> list[CertInfo]:
    """Every ``*.pem`` certificate in ``directory`` (CA first)."""
    d = Path(directory)
    paths = sorted(d.glob("*.pem"), key=lambda p: (p.name != "ca.pem", p.name))
    out = []
    for p in paths:
        cert = _load_cert(p)
        try:
            san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            sans = tuple(str(v.value) for v in san)
        except x509.ExtensionNotFound:
            sans = ()
        try:
            is_ca = cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        except x509.ExtensionNotFound:
            is_ca = False
        out.append(CertInfo(p, common_name(cert), cert.not_valid_after_utc, sans, is_ca))
    return out


def expiry_warnings(
    files: IdentityFiles, soon_days: float = SOON_DAYS, now: dt.datetime | None = None
) -> list[str]:
    """Lines naming the CA / certificate of ``files`` that expire within ``soon_days``."""
    now = now or _now()
    out = []
    for path in (files.ca, files.cert):
        cert = _load_cert(path)
        left = (cert.not_valid_after_utc - now).total_seconds() / 86400.0
        if left < soon_days:
            out.append(f"{path}: certificate expires in {left:.1f} days ({cert.not_valid_after_utc:%Y-%m-%d} UTC); "
                       "rotate it with `hcbf certs rotate`")
    return out


REVOKED_FILE = "revoked.txt"


def revoked(directory: str | os.PathLike) -> set[str]:
    """Identities listed in ``DIR/revoked.txt`` (one per line): the router grants them nothing."""
    path = Path(directory) / REVOKED_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return set()
    return {line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#")}


def revoke(directory: str | os.PathLike, identity: str) -> None:
    """Delete ``identity``'s certificate and key and list it in ``DIR/revoked.txt``.

    Zenoh cannot check revocation lists, and a stolen copy of the certificate keeps its common
    name: so revocation is by identity. A restarted router drops every grant of that identity
    (its sessions can then do nothing); re-admitting it needs a new CA (``init --force``).
    """
    if identity not in IDENTITIES or identity == ROUTER:
        raise ValueError(f"cannot revoke {identity!r}: one of {', '.join(i for i in IDENTITIES if i != ROUTER)}")
    d = Path(directory)
    if not (d / "ca.pem").exists():
        raise CertError(d / "ca.pem", "no CA here")
    names = revoked(d) | {identity}
    _write(d / REVOKED_FILE, ("# identities revoked by `hcbf certs revoke`\n" + "\n".join(sorted(names)) + "\n").encode(), private=False)
    for suffix in (".pem", ".key"):
        (d / f"{identity}{suffix}").unlink(missing_ok=True)
