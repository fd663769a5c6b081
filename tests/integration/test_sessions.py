"""Session set-up beyond the site's default: a config file, peer mode, TLS with a private CA."""

import json
import subprocess
import time

import pytest
import zenoh

from bus import acl
from bus.errors import FleetError
from bus.session import BusConfig, TlsConfig, open_session
from fleet.testing import free_port


def _pingpong(a: zenoh.Session, b: zenoh.Session) -> list[bytes]:
    got: list[bytes] = []
    sub = b.declare_subscriber("fleet/test/ping", lambda s: got.append(s.payload.to_bytes()))
    deadline = time.monotonic() + 5
    while not got and time.monotonic() < deadline:
        a.put("fleet/test/ping", b"hi")
        time.sleep(0.2)
    sub.undeclare()
    return got


def test_peers_talk_directly_from_a_config_file(tmp_path):
    port = free_port()
    path = tmp_path / "peer.json"
    path.write_text(json.dumps({"mode": "peer", "endpoints": [], "listen": [f"tcp/127.0.0.1:{port}"]}))
    a = open_session(BusConfig.load(path))
    b = open_session(BusConfig(mode="peer", endpoints=[f"tcp/127.0.0.1:{port}"]))
    try:
        assert _pingpong(b, a)
    finally:
        a.close()
        b.close()


def test_bad_config_file_is_a_clear_error(tmp_path):
    (tmp_path / "c.json").write_text('{"mode": "client", "endpoint": "oops"}')
    with pytest.raises(FleetError) as e:
        BusConfig.load(tmp_path / "c.json")
    assert e.value.code == "bad_config" and "endpoint" in e.value.message


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True)


def _ca(d, name: str):
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", f"/CN={name}",
             "-keyout", str(d / f"{name}.key"), "-out", str(d / f"{name}.pem"))


@pytest.fixture
def tls_router(tmp_path):
    _ca(tmp_path, "ca")
    _ca(tmp_path, "other-ca")
    (tmp_path / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=localhost", "-keyout", str(tmp_path / "router.key"),
             "-out", str(tmp_path / "router.csr"))
    _openssl("x509", "-req", "-in", str(tmp_path / "router.csr"), "-CA", str(tmp_path / "ca.pem"), "-CAkey",
             str(tmp_path / "ca.key"), "-CAcreateserial", "-days", "2", "-extfile", str(tmp_path / "ext.cnf"),
             "-out", str(tmp_path / "router.pem"))
    (tmp_path / "dict.txt").write_text("robot:robot-secret\n")
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    cfg = acl.router_config(endpoint, str(tmp_path / "dict.txt"), "router-secret",
                            acl.access_control("fleet", ["robot"], []),
                            tls={"root_ca_certificate": str(tmp_path / "ca.pem"),
                                 "listen_certificate": str(tmp_path / "router.pem"),
                                 "listen_private_key": str(tmp_path / "router.key")})
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    yield tmp_path, endpoint
    router.close()


def test_tls_with_user_password(tls_router):
    d, endpoint = tls_router
    good = BusConfig(endpoints=[endpoint], user="robot", password="robot-secret", tls=TlsConfig(str(d / "ca.pem")))
    a, b = open_session(good), open_session(good)
    try:
        assert _pingpong(a, b)
    finally:
        a.close()
        b.close()
    with pytest.raises(FleetError):  # a router whose certificate our CA did not sign
        open_session(BusConfig(endpoints=[endpoint], user="robot", password="robot-secret",
                               tls=TlsConfig(str(d / "other-ca.pem"))))
    with pytest.raises(FleetError):  # plain TCP to a TLS listener
        open_session(BusConfig(endpoints=[endpoint.replace("tls/", "tcp/")], user="robot", password="robot-secret"))
