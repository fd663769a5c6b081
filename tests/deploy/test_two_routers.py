"""Two routers of one site on loopback (what deploy/netns does across namespaces, without them):
a robot on router B works with the gateway on router A, and B's own users are confined by B."""

import subprocess
import sys
import time

import pytest

from bus import client, keys
from bus.certs import CertStore
from bus.errors import FleetError
from bus.session import BusConfig, bus_key, open_session
from bus.site import Site
from fleet.router import init_site
from fleet.testing import free_port


@pytest.fixture
def two_routers(tmp_path):
    site = Site(tmp_path / "site")
    pa, pb = free_port(), free_port()
    init_site(site, "127.0.0.1", pa, tls=True, dns=[])
    store = CertStore(site.data)
    store.issue("router", "b", hosts=["127.0.0.1"])
    store.issue("robot", "r1")
    d = str(site.data)
    procs = []
    logs = site.data / "logs"
    logs.mkdir()
    for name, argv in (("router-a", ["-m", "fleet.router", "--data", d]),
                       ("router-b", ["-m", "fleet.router", "--data", d, "--name", "b", "--listen",
                                     f"tls/127.0.0.1:{pb}", "--connect", f"tls/127.0.0.1:{pa}"]),
                       ("gateway", ["-m", "services.fleet_gateway", "--data", d])):
        with open(logs / f"{name}.log", "wb") as log:
            procs.append(subprocess.Popen([sys.executable, *argv], stdout=log, stderr=subprocess.STDOUT))
    admin = open_session(site.bus("admin"), persistent=True)
    try:
        client.gateway(admin, "user.add", {"name": "alice", "password": "alice-password"}, retry_s=30)
        yield site, admin, f"tls/127.0.0.1:{pb}"
    finally:
        admin.close()
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(20)


def test_a_robot_on_the_second_router_reaches_the_gateway(two_routers):
    site, admin, endpoint_b = two_routers
    cfg = BusConfig(endpoints=[endpoint_b], user="alice", password=bus_key(site.site_id, "alice", "alice-password"),
                    tls=CertStore(site.data).client_tls("robot", "r1"))
    deadline = time.monotonic() + 20
    while True:  # both routers reload with alice within a second or two
        try:
            robot = open_session(cfg)
            break
        except FleetError:
            assert time.monotonic() < deadline, (site.data / "logs" / "router-b.log").read_text()
            time.sleep(0.3)
    try:
        heard = []
        sub = robot.declare_subscriber(keys.user("alice", "notify", "**"), lambda s: heard.append(str(s.key_expr)))
        assert client.as_user(robot, "alice", "stats", retry_s=10)["alice"]["recordings"] == 0
        client.gateway(admin, "request.create", {"policy": "teleop", "task": "t", "users": ["alice"], "episodes": 1})
        deadline = time.monotonic() + 5
        while not heard and time.monotonic() < deadline:
            time.sleep(0.05)
        assert heard, "the gateway's notification did not cross to router B"
        # read-only: asked again on silence (a loaded machine has left a first ask unanswered for 10 s)
        assert len(client.as_user(robot, "alice", "requests", timeout=5, retry_s=30)) == 1
        with pytest.raises(FleetError):  # router B confines its users as router A does
            client.gateway(robot, "user.list", timeout=2)
        sub.undeclare()
    finally:
        robot.close()
