"""`fleet certs`: the site CA, the router's certificate with its SANs, per-robot client certificates."""

import datetime as dt
import ipaddress
import json
import stat
import subprocess
import sys

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from bus.certs import CertStore
from bus.errors import FleetError


def _cert(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def _fleet(*argv, check=True):
    proc = subprocess.run([sys.executable, "-m", "fleet.cli", *argv], capture_output=True, text=True, timeout=60)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_ca_router_and_robot_certificates(tmp_path):
    store = CertStore(tmp_path)
    store.init_ca()
    ca = _cert(store.ca_cert)
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert ca.subject == ca.issuer
    assert _mode(store.ca_key) == 0o600

    router = store.issue("router", "router", hosts=["10.0.0.5", "127.0.0.1"], dns=["fleet.example.org"])
    rc = _cert(router)
    sans = rc.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(sans.get_values_for_type(x509.IPAddress)) == {ipaddress.ip_address("10.0.0.5"),
                                                            ipaddress.ip_address("127.0.0.1")}
    assert sans.get_values_for_type(x509.DNSName) == ["fleet.example.org"]
    eku = rc.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
    assert rc.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "router"
    rc.verify_directly_issued_by(ca)

    robot = store.issue("robot", "r1")
    assert robot == tmp_path / "certs" / "robots" / "r1.pem"
    c = _cert(robot)
    assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "r1"
    assert list(c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value) == [ExtendedKeyUsageOID.CLIENT_AUTH]
    assert not c.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    c.verify_directly_issued_by(ca)
    # Each robot its own key; keys 0600 from the first byte, certificates readable.
    store.issue("robot", "r2")
    keys = [tmp_path / "certs" / "robots" / f"r{i}.key" for i in (1, 2)]
    assert keys[0].read_bytes() != keys[1].read_bytes()
    assert all(_mode(k) == 0o600 for k in keys) and _mode(robot) == 0o644
    assert not list((tmp_path / "certs").rglob(".*.tmp"))

    tls = store.client_tls("robot", "r1")
    assert (tls.root_ca, tls.cert, tls.key) == (str(store.ca_cert), str(robot), str(keys[0]))
    infos = {(i.kind, i.name): i for i in store.list()}
    assert set(infos) == {("ca", "OpenBot-Fleet site CA"), ("router", "router"), ("robot", "r1"), ("robot", "r2")}
    assert all(i.signed_by_ca for i in infos.values())
    assert 800 < infos[("robot", "r1")].days_left() <= 825


def test_a_second_router_has_its_own_key_and_the_common_name_router(tmp_path):
    store = CertStore(tmp_path)
    store.init_ca()
    store.issue("router", "router", hosts=["10.0.0.1"])
    path = store.issue("router", "site-b", hosts=["10.0.0.2"])
    assert path == tmp_path / "certs" / "routers" / "site-b.pem"
    assert _cert(path).subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "router"
    assert store.router_tls("site-b")["listen_certificate"] == str(path)
    assert store.router_tls("site-c")["listen_certificate"] == str(tmp_path / "certs" / "router.pem")
    assert store.router_tls()["enable_mtls"] is True


def test_bad_names_and_overwrites_are_refused(tmp_path):
    store = CertStore(tmp_path)
    with pytest.raises(FleetError) as e:
        store.issue("robot", "r1")  # no CA yet
    assert e.value.code == "no_certs"
    store.init_ca()
    for bad in ["", "../evil", "a/b", "-r1", ".hidden", "x" * 65, "r 1", "r1\n"]:
        with pytest.raises(FleetError) as e:
            store.issue("robot", bad)
        assert e.value.code == "invalid", bad
    for reserved in ["router", "Router", "ca"]:  # routers admit each other by CN=router
        with pytest.raises(FleetError) as e:
            store.issue("robot", reserved)
        assert "reserved" in e.value.message
        with pytest.raises(FleetError):
            store.issue("service", reserved)
    with pytest.raises(FleetError) as e:
        store.issue("router", "router")  # a router certificate without addresses
    assert "--host" in e.value.message
    with pytest.raises(FleetError):
        store.issue("router", "router", hosts=["not-an-ip"])
    for bad_dns in ["bad name!", "fleet.lan\n"]:
        with pytest.raises(FleetError):
            store.issue("router", "router", dns=[bad_dns])
    with pytest.raises(ValueError):
        store.leaf("user", "alice")
    assert not (tmp_path / "certs" / "robots").exists() and not (tmp_path / "certs" / "router.pem").exists()

    first = store.issue("robot", "r1").read_bytes()
    with pytest.raises(FleetError) as e:
        store.issue("robot", "r1")
    assert e.value.code == "exists"
    assert store.issue("robot", "r1", force=True).read_bytes() != first
    with pytest.raises(FleetError) as e:
        store.init_ca()  # a new CA would invalidate every certificate it signed
    assert e.value.code == "exists"


def test_validity_is_capped_by_the_ca_and_a_foreign_certificate_is_not_ours(tmp_path):
    store = CertStore(tmp_path / "a")
    store.init_ca(days=30)
    path = store.issue("robot", "r1", days=400)
    assert _cert(path).not_valid_after_utc <= _cert(store.ca_cert).not_valid_after_utc
    assert _cert(path).not_valid_before_utc < dt.datetime.now(dt.UTC)  # backdated: robots' clocks drift
    other = CertStore(tmp_path / "b")
    other.init_ca()
    foreign = other.issue("robot", "r1")
    assert not store.info(foreign, "robot").signed_by_ca and other.info(foreign, "robot").signed_by_ca


def test_fleet_certs_command_line(tmp_path):
    data = str(tmp_path / "site")
    _fleet("certs", "init", "--data", data)
    out = json.loads(_fleet("certs", "router", "--data", data, "--host", "10.1.2.3", "--dns", "fleet.lan",
                            "--json").stdout)
    assert set(out["sans"]) == {"10.1.2.3", "fleet.lan"} and out["signed_by_ca"]
    text = _fleet("certs", "robot", "r7", "--data", data).stdout
    assert "robots/r7.pem" in text and '"key"' in text  # the bus config to copy to the robot
    listed = json.loads(_fleet("certs", "list", "--data", data, "--json").stdout)
    assert [(c["kind"], c["name"]) for c in listed] == [("ca", "OpenBot-Fleet site CA"), ("router", "router"),
                                                        ("robot", "r7")]
    bad = _fleet("certs", "robot", "../x", "--data", data, check=False)
    assert bad.returncode != 0 and "certificate name" in (bad.stderr + bad.stdout)
    again = _fleet("certs", "init", "--data", data, check=False)
    assert again.returncode != 0 and "--force" in (again.stderr + again.stdout)
    for days in ("0", "-5"):  # 0 issued one already expired, -5 was a traceback
        short = _fleet("certs", "robot", "r8", "--days", days, "--data", data, check=False)
        assert short.returncode == 2 and "at least 1" in short.stderr and "Traceback" not in short.stderr
