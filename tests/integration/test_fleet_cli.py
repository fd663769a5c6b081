"""The `fleet` command as a user runs it: up, status, users, requests, stats; deaths reported; clean stops."""

import json
import os
import signal
import subprocess
import sys
import time

from fleet.testing import LocalSite


def fleet(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fleet.cli", *args], input=stdin, capture_output=True, text=True,
                          timeout=60)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] != "Z"


def test_cli_round_trip(site: LocalSite):
    d = str(site.data)
    assert fleet("users", "add", "carol", "--password-stdin", "--data", d, stdin="carol-password\n").returncode == 0
    users = json.loads(fleet("users", "list", "--json", "--data", d).stdout)
    assert [u["name"] for u in users] == ["carol"]
    r = fleet("requests", "create", "--task", "to the door", "--users", "carol", "--episodes", "3", "--json",
              "--data", d)
    assert json.loads(r.stdout)["episodes"] == 3
    assert "to the door" in fleet("requests", "list", "--data", d).stdout
    status = json.loads(fleet("status", "--json", "--data", d).stdout)
    assert "gateway" in status["services"] and status["counts"]["users"] == 1
    assert status["counts"]["requests_open"] == 1
    assert json.loads(fleet("stats", "--json", "--data", d).stdout)["carol"]["recordings"] == 0
    bad = fleet("requests", "create", "--task", "x", "--users", "nobody", "--data", d)
    assert bad.returncode == 2 and "unknown users" in bad.stderr and "Traceback" not in bad.stderr
    short = fleet("users", "add", "dave", "--password-stdin", "--data", d, stdin="short\n")
    assert short.returncode == 2 and "at least 8" in short.stderr
    assert fleet("users", "disable", "carol", "--data", d).stdout.strip() == "disabled carol"
    assert fleet("users", "enable", "carol", "--data", d).stdout.strip() == "enabled carol"
    assert json.loads(fleet("users", "list", "--json", "--data", d).stdout)[0]["disabled"] is False
    renewed = fleet("users", "password", "carol", "--password-stdin", "--data", d, stdin="carol-new-password\n")
    assert renewed.returncode == 0 and "new password for carol" in renewed.stdout
    negative = fleet("requests", "create", "--task", "x", "--users", "carol", "--episodes", "-3", "--data", d)
    assert negative.returncode == 2 and "(--episodes: must be in [1, 100000])" in negative.stderr, negative.stderr


def test_sigterm_stops_every_process(tmp_path):
    site = LocalSite(tmp_path / "site")
    site.start()
    pids = site.pids()
    site.proc.send_signal(signal.SIGTERM)
    assert site.proc.wait(30) == 0
    assert not any(alive(p) for p in pids.values())
    out = site.proc.stdout.read()
    assert "fleet: stopped" in out
    # the site says it is stopped, rather than that nothing answers
    status = fleet("status", "--data", str(site.data))
    assert status.returncode == 2 and "is not running (its router, pid" in status.stderr, status.stderr
    # where the page is, which the port asked for may not be (another site's dashboard on it)
    url = json.loads((site.data / "run" / "dashboard.json").read_text())["url"]
    assert f"fleet: the dashboard is at {url}" in out


def test_a_dead_service_is_reported_not_hidden(tmp_path):
    site = LocalSite(tmp_path / "site")
    site.start()
    try:
        pids = site.pids()
        site.kill("gateway")
        rc = site.proc.wait(30)
        out = site.proc.stdout.read()
    finally:
        site.stop()  # a no-op when fleet up has stopped itself, as it should
    assert rc == 1
    assert "gateway died" in out and "gateway.log" in out
    time.sleep(0.5)
    assert not alive(pids["router"])  # the rest was stopped, not left behind


def test_status_without_a_site_is_a_clear_error(tmp_path):
    r = fleet("status", "--data", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "fleet up" in r.stderr
