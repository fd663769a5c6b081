"""deploy/: the router configurations are what the router really opens with, and the systemd units
name modules and options that exist."""

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from bus.site import Site, write_private
from fleet.router import init_site, router_config
from fleet.testing import free_port

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"


def _run(*argv, check=True):
    proc = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=120, cwd=REPO)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_router_examples_are_current_and_valid_zenoh_configs():
    _run(str(DEPLOY / "router" / "examples.py"), "--check")
    for name in ("development.json5", "production.json5", "production-site-b.json5"):
        text = (DEPLOY / "router" / name).read_text()
        zenoh.Config.from_json5(text)  # Zenoh checks every key against its own schema
        cfg = json.loads("\n".join(line for line in text.splitlines() if not line.startswith("//")))
        assert cfg["mode"] == "router" and cfg["access_control"]["default_permission"] == "deny"
        assert cfg["transport"]["auth"]["usrpwd"]["password"].startswith("<")  # no secret in the repository
        users = {s["id"] for s in cfg["access_control"]["subjects"]}
        assert {"services", "user-alice", "user-bob"} <= users
        tls = cfg["transport"].get("link", {}).get("tls")
        if name == "development.json5":
            assert tls is None and cfg["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
        else:
            assert tls["enable_mtls"] and tls["root_ca_certificate"] == "/var/lib/fleet/certs/ca.pem"
            assert {"id": "routers", "cert_common_names": ["router"]} in cfg["access_control"]["subjects"]
    b = json.loads("\n".join(x for x in (DEPLOY / "router" / "production-site-b.json5").read_text().splitlines()
                             if not x.startswith("//")))
    assert b["connect"]["endpoints"] == ["tls/10.0.0.5:7447"] and b["connect"]["timeout_ms"] == -1
    assert b["transport"]["link"]["tls"]["listen_certificate"].endswith("certs/routers/site-b.pem")


def test_print_config_is_the_config_the_router_opens(tmp_path):
    data = tmp_path / "site"
    port = free_port()
    out = _run("-m", "fleet.cli", "service", "router", "--data", str(data), "--init", "--tls", "--host", "127.0.0.1",
               "--port", str(port)).stdout
    assert f"tls/127.0.0.1:{port}" in out
    site = Site(data)
    write_private(site.users_path, json.dumps({"alice": "k-alice"}))
    printed = json.loads(_run("-m", "fleet.cli", "service", "router", "--data", str(data), "--print-config").stdout)
    real = router_config(site)
    assert real["transport"]["auth"]["usrpwd"]["password"] == site.service_keys()["router"]
    real["transport"]["auth"]["usrpwd"]["password"] = printed["transport"]["auth"]["usrpwd"]["password"]
    assert printed == real
    assert site.service_keys()["router"] not in json.dumps(printed)
    # And Zenoh opens it: a real router on that config.
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(router_config(site))))
    session.close()
    bad = _run("-m", "fleet.router", "--data", str(data), "--connect", "tcp/127.0.0.1:1", "--print-config",
               check=False)
    assert bad.returncode == 2 and "tls/ only" in bad.stderr


def test_development_site_init_has_no_tls_and_no_certificates(tmp_path):
    site = Site(tmp_path / "site")
    init_site(site, "127.0.0.1", 7447, tls=False, dns=[])
    cfg = router_config(site)
    assert cfg["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"] and "tls" not in cfg["transport"]["link"]
    assert not (site.data / "certs").exists()
    assert (site.data / "router" / "dictionary.txt").stat().st_mode & 0o777 == 0o600


UNITS = sorted((DEPLOY / "systemd").glob("*.service"))


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="needs systemd-analyze")
def test_systemd_units_verify_clean(tmp_path):
    for src in [*UNITS, DEPLOY / "systemd" / "fleet.target"]:
        text = src.read_text().replace("/opt/openbot-fleet/venv/bin/python", sys.executable)
        text = text.replace("WorkingDirectory=/opt/openbot-fleet", f"WorkingDirectory={REPO}")
        (tmp_path / src.name.replace("@.", "@test.")).write_text(text)
    names = sorted(str(p) for p in tmp_path.iterdir())
    proc = subprocess.run(["systemd-analyze", "verify", "--man=no", *names], capture_output=True, text=True,
                          timeout=60, env={"SYSTEMD_LOG_LEVEL": "notice", "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0 and not (proc.stdout + proc.stderr).strip(), proc.stdout + proc.stderr


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_systemd_units_run_modules_and_options_that_exist(unit):
    text = unit.read_text()
    exec_start = re.search(r"^ExecStart=(.*)$", text, re.M).group(1).split()
    assert exec_start[:2] == ["/opt/openbot-fleet/venv/bin/python", "-m"]
    module = exec_start[2]
    spec = importlib.util.find_spec(module)
    if spec is None and module == "services.learner.online":
        pytest.skip("services.learner.online is not in this checkout yet")
    assert spec is not None, module
    origin = Path(spec.origin)
    source = "".join(p.read_text() for p in origin.parent.glob("*.py")) + "".join(
        p.read_text() for p in (REPO / "fleet").glob("*.py"))  # service_main adds --data
    for flag in (a for a in exec_start[3:] if a.startswith("--")):
        assert f'"{flag}"' in source, f"{unit.name}: {module} has no {flag}"
    env = (DEPLOY / "systemd" / "fleet.env").read_text()
    for var in set(re.findall(r"\$\{(\w+)\}", text)):  # set in fleet.env, or shown for the unit's own env file
        assert f"{var}=" in env or f"{var}=" in text, f"{unit.name}: nothing sets {var}"


def test_a_later_start_keeps_the_sites_endpoint_unless_told(tmp_path):
    """`fleet up` without --tls on a TLS site turned it into plain TCP on the default port."""
    site = Site(tmp_path / "site")
    init_site(site, "127.0.0.1", 17448, True, [])
    init_site(site, None, None, None, [])  # fleet up --data DIR, nothing else
    assert site.config()["endpoint"] == "tls/127.0.0.1:17448"
    init_site(site, None, 17449, None, [])
    assert site.config()["endpoint"] == "tls/127.0.0.1:17449"
    init_site(site, None, None, False, [])  # --no-tls
    assert site.config()["endpoint"] == "tcp/127.0.0.1:17449"
    fresh = Site(tmp_path / "fresh")
    fresh.init()
    assert fresh.config()["endpoint"] == "tcp/127.0.0.1:7447"
