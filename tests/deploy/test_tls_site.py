"""A site started with `fleet up --tls`: TLS with mutual TLS on the router, user/password and the ACL
on top. A robot with its own certificate gets in and works; without one, or with a certificate of
another CA, or over plain TCP, it is refused before user/password is even asked."""

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bus import client
from bus.certs import CertStore
from bus.errors import FleetError
from bus.session import BusConfig, TlsConfig, bus_key, open_session
from fleet.testing import LocalSite, synthetic_recording


class TlsSite(LocalSite):
    """LocalSite with `fleet up --tls`: the site's CA and certificates are made on the first start."""

    def start(self, timeout: float = 60.0) -> None:
        argv = [sys.executable, "-m", "fleet.cli", "up", "--tls", "--data", str(self.data), "--port", str(self.port)]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"fleet up --tls exited: {self.proc.stdout.read() if self.proc.stdout else ''}")
            if (self.data / "site.json").exists() and self.online("gateway"):
                return
            time.sleep(0.3)
        raise TimeoutError("the TLS site did not come up")

    def endpoint(self) -> str:
        return f"tls/127.0.0.1:{self.port}"

    def robot_config(self, user: str, password: str, tls: TlsConfig | None) -> BusConfig:
        return BusConfig(endpoints=[self.endpoint()], user=user, password=bus_key(self.site.site_id, user, password),
                         tls=tls)

    def user_config(self, user: str, password: str) -> BusConfig:
        return self.robot_config(user, password, CertStore(self.data).client_tls("robot", "r1"))


@pytest.fixture(scope="module")
def tls_site(tmp_path_factory) -> Iterator[TlsSite]:
    data = tmp_path_factory.mktemp("tls") / "site"
    with TlsSite(data) as s:
        CertStore(data).issue("robot", "r1")
        s.add_user("alice", "alice-password")  # through the robot's certificate (user_config)
        yield s


def _refused(cfg: BusConfig) -> None:
    with pytest.raises(FleetError) as e:
        s = open_session(cfg)
        s.close()
    assert e.value.code == "bus_unreachable"


def test_site_certificates_and_the_router_listens_on_tls_only(tls_site: TlsSite):
    store = CertStore(tls_site.data)
    names = {(i.kind, i.name) for i in store.list()}
    assert {("ca", "OpenBot-Fleet site CA"), ("router", "router"), ("service", "gateway"), ("service", "admin"),
            ("robot", "r1")} <= names
    assert "127.0.0.1" in store.info(store.leaf("router", "router")[0], "router").sans
    assert tls_site.site.config()["endpoint"] == tls_site.endpoint()
    _refused(BusConfig(endpoints=[f"tcp/127.0.0.1:{tls_site.port}"], user="admin",
                       password=tls_site.site.service_keys()["admin"]))


def test_a_robot_with_its_certificate_and_password_works(tls_site: TlsSite):
    robot = open_session(tls_site.user_config("alice", "alice-password"))
    try:
        rid = tls_site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"],
                                                  "episodes": 1})["request_id"]
        claim = client.as_user(robot, "alice", "claim", {"request_id": rid, "robot": "r1"}, retry_s=5)
        res = client.upload(robot, "alice", claim["claim_id"], synthetic_recording("alice", claim["claim_id"], rid))
        assert res["accepted"]
        assert client.as_user(robot, "alice", "stats")["alice"]["recordings"] == 1
        # The ACL still holds with a certificate: the robot's user is no service.
        with pytest.raises(FleetError):
            client.gateway(robot, "user.list", timeout=2)
    finally:
        robot.close()


def test_no_certificate_a_foreign_ca_or_a_wrong_password_is_refused(tls_site: TlsSite, tmp_path: Path):
    store = CertStore(tls_site.data)
    ca_only = TlsConfig(root_ca=str(store.ca_cert))  # the router is trusted, but the robot shows no certificate
    _refused(tls_site.robot_config("alice", "alice-password", ca_only))

    other = CertStore(tmp_path / "other")
    other.init_ca()
    other.issue("robot", "r1")
    theirs = other.client_tls("robot", "r1")
    # A robot certificate of another CA, even while trusting this site's router: mTLS refuses it.
    _refused(tls_site.robot_config("alice", "alice-password", TlsConfig(str(store.ca_cert), theirs.cert, theirs.key)))
    # Trusting only the other CA: the router's certificate is refused by the robot.
    _refused(tls_site.robot_config("alice", "alice-password", theirs))
    # The right certificate does not stand in for the password.
    _refused(tls_site.robot_config("alice", "wrong-password", store.client_tls("robot", "r1")))
    _refused(tls_site.robot_config("mallory", "alice-password", store.client_tls("robot", "r1")))
    # And after all that, the right robot still gets in.
    s = open_session(tls_site.user_config("alice", "alice-password"))
    assert client.as_user(s, "alice", "stats", retry_s=5)["alice"]["recordings"] >= 0
    s.close()


def _robot_host(tls_site: TlsSite, folder: Path, cert: str) -> Path:
    """A robot's own machine: no site folder, only the three files `fleet certs robot` names and a bus config
    that points at them by relative paths."""
    store = CertStore(tls_site.data)
    store.issue("robot", cert)
    tls = store.client_tls("robot", cert)
    folder.mkdir(parents=True)
    for src, name in ((tls.root_ca, "ca.pem"), (tls.cert, f"{cert}.pem"), (tls.key, f"{cert}.key")):
        (folder / name).write_bytes(Path(src).read_bytes())
    BusConfig(endpoints=[tls_site.endpoint()], user="bob", password="ignored: each worker's own key is used",
              tls=TlsConfig(root_ca="ca.pem", cert=f"{cert}.pem", key=f"{cert}.key")).save(folder / "bus.json")
    return folder / "bus.json"


def test_a_sim_robot_with_its_certificate_records_over_tls(tls_site: TlsSite, tmp_path: Path):
    """`python -m robots.sim --bus-config`: the endpoints and TLS of the file, each worker's own bus key."""
    tls_site.add_user("bob", "bob-password")
    rid = tls_site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["bob"],
                                              "episodes": 1})["request_id"]
    bus = _robot_host(tls_site, tmp_path / "robot-host", "sim-1")
    workers, report = tmp_path / "workers.json", tmp_path / "report.json"
    workers.write_text('{"bob": "bob-password"}')
    proc = subprocess.run([sys.executable, "-m", "robots.sim", "--data", str(tmp_path / "robot-host" / "data"),
                           "--workers", str(workers), "--bus-config", str(bus), "--site-id", tls_site.site.site_id,
                           "--max-episodes", "1", "--max-duration", "15", "--report", str(report)],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "(TLS, certificate" in proc.stderr
    robot = json.loads(report.read_text())["robots"][0]
    assert len(robot["submitted"]) == 1 and not robot["pending"], robot
    assert robot["results"][robot["submitted"][0]]["accepted"], robot
    ours = [e for e in tls_site.gateway("episodes", {"user": "bob"}) if e["accepted"]]
    assert [e["sha"] for e in ours] == robot["submitted"] and ours[0]["request_id"] == rid


def test_robots_refuse_a_tls_endpoint_without_a_bus_config_and_read_one(tls_site: TlsSite, tmp_path: Path):
    workers = tmp_path / "workers.json"
    workers.write_text('{"bob": "bob-password"}')
    proc = subprocess.run([sys.executable, "-m", "robots.sim", "--data", str(tmp_path / "d"), "--workers",
                           str(workers), "--site-id", "x", "--endpoint", tls_site.endpoint()],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--bus-config" in proc.stderr, proc.stderr
    # The real robot's adapter reads the same file: endpoints and TLS from it, the user and key its own.
    from robots.real.adapter import bus_config, parse_args

    bus = _robot_host(tls_site, tmp_path / "robot-host", "real-1")
    args = parse_args(["--port", "/dev/null", "--user", "alice", "--password-file", "pw", "--site-id",
                       tls_site.site.site_id, "--bus-config", str(bus)])
    cfg = bus_config(args, "alice-password")
    assert cfg.endpoints == [tls_site.endpoint()] and cfg.user == "alice"
    assert cfg.tls and cfg.tls.cert == str((tmp_path / "robot-host" / "real-1.pem").resolve())
    s = open_session(cfg)  # and the router lets it in
    assert client.as_user(s, "alice", "stats", retry_s=5)["alice"]["recordings"] >= 0
    s.close()
    (tmp_path / "robot-host" / "real-1.key").unlink()
    with pytest.raises(FleetError, match=r"tls\.key"):
        bus_config(args, "alice-password")
