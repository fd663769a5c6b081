"""The site's private certificate authority and the certificates it signs (EC P-256, SHA-256).

    <data>/certs/ca.pem, ca.key                 the site CA (self-signed; the key is 0600)
    <data>/certs/router.pem, router.key         the router's certificate: its addresses as SANs,
                                                server and client auth (a router also connects to others)
    <data>/certs/routers/<name>.pem, .key       more routers of the site (`fleet certs router --name`),
                                                each with its own key and addresses
    <data>/certs/services/<name>.pem, .key      each service's client certificate (mutual TLS)
    <data>/certs/robots/<name>.pem, .key        one client certificate per robot, CN=<name>

The router (`fleet up --tls`) listens on TLS with mutual TLS: a peer that shows no certificate
signed by this CA is refused before user/password is even asked. Zenoh has no revocation list, so
a stolen robot is shut out by disabling its user (`fleet users disable`), which is why the router
keeps user/password and the ACL on top of the certificates.

Every router certificate has the common name `router` (ROUTER_CN), whatever the router's name: the
routers of a site admit each other by it (bus/acl.py), since a router that dials another learns
no user name for it. So `router` (and `ca`) are refused as names of robots and services.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from bus.errors import FleetError
from bus.keys import SERVICES
from bus.session import TlsConfig

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\Z")  # \Z: `$` would let a trailing newline in
ROUTER_CN = "router"
RESERVED = {ROUTER_CN, "ca"}  # never the name of a robot's or service's certificate
CA_DAYS = 3650
LEAF_DAYS = 825  # the most that public CAs allow for a leaf; robots are re-issued well before
# A certificate is valid from a little before it is made: clocks of robots drift.
BACKDATE = dt.timedelta(minutes=5)


@dataclass(frozen=True)
class CertInfo:
    path: Path
    kind: str  # ca | router | service | robot
    name: str
    not_after: dt.datetime
    sans: list[str]
    signed_by_ca: bool

    def days_left(self, now: dt.datetime | None = None) -> float:
        now = now or dt.datetime.now(dt.UTC)
        return (self.not_after - now).total_seconds() / 86400

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "path": str(self.path),
                "not_after": self.not_after.isoformat(), "days_left": round(self.days_left(), 1),
                "sans": self.sans, "signed_by_ca": self.signed_by_ca}


class CertStore:
    """The certificate files of one data folder."""

    def __init__(self, data: Path):
        self.dir = Path(data) / "certs"

    @property
    def ca_cert(self) -> Path:
        return self.dir / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.dir / "ca.key"

    def leaf(self, kind: str, name: str) -> tuple[Path, Path]:
        """The (certificate, key) paths of a router, service or robot."""
        if kind == "router":
            base = self.dir / "router" if name == "router" else self.dir / "routers" / name
        elif kind in ("service", "robot"):
            base = self.dir / f"{kind}s" / name
        else:
            raise ValueError(f"unknown certificate kind {kind!r}")
        return base.with_name(base.name + ".pem"), base.with_name(base.name + ".key")

    def has_ca(self) -> bool:
        return self.ca_cert.exists() and self.ca_key.exists()

    # --- issuing --------------------------------------------------------------------------------

    def init_ca(self, common_name: str = "OpenBot-Fleet site CA", days: int = CA_DAYS, force: bool = False) -> Path:
        if self.has_ca() and not force:
            raise FleetError("exists", f"{self.ca_cert} already exists; a new CA invalidates every certificate "
                             "it signed (routers, services, robots): pass --force to replace it anyway")
        key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
        now = dt.datetime.now(dt.UTC)
        cert = (
            x509.CertificateBuilder()
            .subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - BACKDATE).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256())
        )
        _write(self.ca_key, _key_pem(key), private=True)
        _write(self.ca_cert, cert.public_bytes(serialization.Encoding.PEM))
        return self.ca_cert

    def issue(self, kind: str, name: str, *, hosts: list[str] | None = None, dns: list[str] | None = None,
              days: int = LEAF_DAYS, force: bool = False) -> Path:
        """Signs a router, service or robot certificate with the site CA; returns the certificate's path.

        A router gets its addresses and names as SANs (clients check them) and may act as a TLS
        client too (it connects to the routers of other sites); services and robots are clients only.
        """
        if not NAME_RE.match(name):
            raise FleetError("invalid", f"certificate name {name!r}: use 1-64 of A-Za-z0-9_.- (starting with a "
                             "letter or digit)")
        if kind != "router" and name.lower() in RESERVED:
            raise FleetError("invalid", f"{name!r} is reserved: the routers of a site admit each other by the "
                             f"common name {ROUTER_CN!r}, so no {kind} may carry it")
        cert_path, key_path = self.leaf(kind, name)
        if cert_path.exists() and not force:
            raise FleetError("exists", f"{cert_path} already exists; pass --force to issue a new one")
        ca_cert, ca_key = self._load_ca()
        sans = _sans(hosts or [], dns or [])
        if kind == "router" and not sans:
            raise FleetError("invalid", "a router certificate needs at least one --host or --dns: clients check "
                             "the address they dial against it")
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        not_after = min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc)
        usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if kind == "router" else [])
        subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ROUTER_CN if kind == "router" else name),
                             x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, kind)])
        builder = (
            x509.CertificateBuilder()
            .subject_name(subject).issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - BACKDATE).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        )
        if sans:
            builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        _write(key_path, _key_pem(key), private=True)
        _write(cert_path, cert.public_bytes(serialization.Encoding.PEM))
        return cert_path

    def ensure_site(self, hosts: list[str], dns: list[str]) -> None:
        """What `fleet up --tls` needs: the CA, a router certificate that covers `hosts` and `dns`, and a
        client certificate for each service (they run on the site's own machine, so it issues them)."""
        if not self.has_ca():
            self.init_ca()
        router, _ = self.leaf("router", "router")
        wanted = {str(s.value) for s in _sans(hosts, dns)}
        if not router.exists() or not wanted <= set(self.info(router, "router").sans):
            covered = set(self.info(router, "router").sans) if router.exists() else set()
            all_sans = sorted(covered | wanted)
            self.issue("router", "router", hosts=[s for s in all_sans if is_ip(s)],
                       dns=[s for s in all_sans if not is_ip(s)], force=True)
        for service in SERVICES:
            if service != "router" and not self.leaf("service", service)[0].exists():
                self.issue("service", service)

    # --- reading --------------------------------------------------------------------------------

    def client_tls(self, kind: str, name: str) -> TlsConfig:
        """The TLS part of a service's or robot's bus config: the CA, and its own certificate if it has one."""
        if not self.ca_cert.exists():
            raise FleetError("no_certs", f"no CA at {self.ca_cert}: run `fleet certs init --data {self.dir.parent}` "
                             "(or `fleet up --tls`, which makes it)")
        cert, key = self.leaf(kind, name)
        if not cert.exists():
            return TlsConfig(root_ca=str(self.ca_cert))
        return TlsConfig(root_ca=str(self.ca_cert), cert=str(cert), key=str(key))

    def router_tls(self, name: str = "router") -> dict[str, Any]:
        """The router's `transport.link.tls`: its certificate for listening and for connecting to other
        routers, and mutual TLS (every peer shows a certificate that the site CA signed). A router with
        a certificate of its own (certs/routers/<name>.pem) uses it, the others the site's router.pem."""
        cert, key = self.leaf("router", name)
        if not cert.exists():
            cert, key = self.leaf("router", "router")
        if not (self.ca_cert.exists() and cert.exists()):
            raise FleetError("no_certs", f"the router needs {self.ca_cert} and {cert}: run `fleet up --tls "
                             f"--data {self.dir.parent}`, or `fleet certs init` and `fleet certs router`")
        return {"root_ca_certificate": str(self.ca_cert),
                "listen_certificate": str(cert), "listen_private_key": str(key),
                "connect_certificate": str(cert), "connect_private_key": str(key),
                "enable_mtls": True}

    def info(self, path: Path, kind: str) -> CertInfo:
        cert = _load_cert(path)
        try:
            san_ext = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            sans = [str(v) for v in san_ext.get_values_for_type(x509.IPAddress)] + list(
                san_ext.get_values_for_type(x509.DNSName))
        except x509.ExtensionNotFound:
            sans = []
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        name = path.stem if kind == "router" else str(cn[0].value) if cn else ""  # routers: all CN=router
        return CertInfo(path, kind, name, cert.not_valid_after_utc, sans, self._signed_by_ca(cert))

    def list(self) -> list[CertInfo]:
        found: list[CertInfo] = []
        if self.ca_cert.exists():
            found.append(self.info(self.ca_cert, "ca"))
        router, _ = self.leaf("router", "router")
        if router.exists():
            found.append(self.info(router, "router"))
        for p in sorted((self.dir / "routers").glob("*.pem")):
            found.append(self.info(p, "router"))
        for kind in ("service", "robot"):
            for p in sorted((self.dir / f"{kind}s").glob("*.pem")):
                found.append(self.info(p, kind))
        return found

    def _load_ca(self) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
        if not self.has_ca():
            raise FleetError("no_certs", f"no CA at {self.dir}: run `fleet certs init --data {self.dir.parent}` first")
        key = serialization.load_pem_private_key(self.ca_key.read_bytes(), password=None)
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise FleetError("bad_certs", f"{self.ca_key} is not an EC key")
        return _load_cert(self.ca_cert), key

    def _signed_by_ca(self, cert: x509.Certificate) -> bool:
        if not self.ca_cert.exists():
            return False
        try:
            cert.verify_directly_issued_by(_load_cert(self.ca_cert))
        except (ValueError, TypeError, InvalidSignature):
            return False
        return True


def is_ip(s: str) -> bool:
    try:
        ipaddress.ip_address(s)
    except ValueError:
        return False
    return True


def _sans(hosts: list[str], dns: list[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            raise FleetError("invalid", f"--host {h!r} is not an IP address (names go to --dns)") from None
    for d in dns:
        if not re.match(r"^[A-Za-z0-9*]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?\Z", d):
            raise FleetError("invalid", f"--dns {d!r} is not a host name")
        out.append(x509.DNSName(d))
    return out


def _load_cert(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as e:
        raise FleetError("bad_certs", f"cannot read the certificate {path}: {e}") from e


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _write(path: Path, data: bytes, private: bool = False) -> None:
    """Atomic, so that a reader never sees half a key; keys are 0600 from the first byte."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
