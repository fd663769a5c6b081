"""The multi-host run in Linux network namespaces (deploy/netns/multihost.py): a router per site,
services on one host, the robot on another, a link cut and restored; and its teardown on SIGKILL."""

import importlib.util
import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "deploy" / "netns" / "multihost.py"
_spec = importlib.util.spec_from_file_location("netns_multihost", SCRIPT)
multihost = importlib.util.module_from_spec(_spec)
sys.modules["netns_multihost"] = multihost  # its dataclasses look their module up
_spec.loader.exec_module(multihost)

WHY = multihost.netns_unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"network namespaces unavailable: {WHY}")


def _ours(tag: str) -> list[str]:
    return [ns for ns in multihost.existing_namespaces() if ns.endswith(f"-{tag}")]


def test_a_link_cut_loses_no_episode_and_doubles_none():
    tag = secrets.token_hex(3)
    # The trunk (router A - router B) goes down for 6 s once the gateway holds the third upload and before
    # its answer is back; with the routers' lease at 3 s the link between them, and the answer on it, is
    # dropped: the robot sends the upload again (same command_id) after the link is back.
    proc = subprocess.run([sys.executable, str(SCRIPT), "run", "--cut-s", "6", "--lease-ms", "3000", "--episodes", "5",
                           "--cut-after", "2", "--tag", tag, "--json"], capture_output=True, text=True, timeout=150)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (res["lost"], res["duplicated"]) == (0, 0), res
    assert res["uploaded"] == res["accepted_at_gateway"] == 5 and res["ok"] and not res["failed"], res
    assert res["cut_answer_lost"] and res["cut_upload_sends"] > 1, res  # the answer was lost, the retry answered
    assert all(a == b for a, b in (v.split("/") for v in res["requests_filled"].values())), res
    # The loop across the hosts: the robot ran v1, heard v2 promoted after the cut, and ran it.
    assert res["policies"] == {"control-v1": 3, "control-v2": 2} and "control-v2" in res["heard_live"], res
    assert not res["stray_listeners"] and res["listening"][f"fleet-site-a-{tag}"] == ["10.200.1.1:7447"], res
    assert _ours(tag) == []


def test_the_whole_loop_across_the_hosts_with_the_learner_and_sim_robots():
    """--loop learner: the online learner on the services' host, `python -m robots.sim` in policy mode on the
    robots' host over TLS (its certificate, --bus-config) through router B; the trunk is cut while they drive."""
    tag = secrets.token_hex(3)
    proc = subprocess.run([sys.executable, str(SCRIPT), "run", "--loop", "learner", "--cut-s", "6", "--lease-ms",
                           "3000", "--cut-after", "2", "--tag", tag, "--json"], capture_output=True, text=True,
                          timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["ok"] and not res["failed"] and (res["lost"], res["duplicated"]) == (0, 0), res
    assert res["uploaded"] == res["accepted_at_gateway"] >= 3 and res["learned_once"], res
    # The learner published the shipped policy first (control-v1), then trained versions that the robots ran.
    assert res["policies"].get("control-v1", 0) >= 2 and res["trained"] and res["trained_episodes"] >= 1, res
    assert set(res["policies"]) <= {"control-v1", *res["trained"]}, res
    # No recording refused: a promotion drains the previous request, so the claims held on it still upload.
    assert res["refused"] == 0 and res["rejected"] == 0, res
    assert not res["stray_listeners"] and res["listening"][f"fleet-site-b-{tag}"] == ["10.200.2.1:7447"], res
    assert _ours(tag) == []


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_killed_run_still_deletes_its_namespaces(sig):
    tag = secrets.token_hex(3)
    run = subprocess.Popen([sys.executable, str(SCRIPT), "run", "--cut-s", "60", "--episodes", "6", "--tag", tag],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        # SIGKILL: once the routers, services and the robot run; SIGTERM: once anything runs in them
        while len(_ours(tag)) < 3 or not _pids(tag, "robots" if sig == signal.SIGKILL else ""):
            assert run.poll() is None and time.monotonic() < deadline, "the run did not get going"
            time.sleep(0.3)
        inside = [int(p) for p in _pids(tag)]
        os.kill(run.pid, sig)
        run.wait()
        deadline = time.monotonic() + 20
        while _ours(tag):
            assert time.monotonic() < deadline, f"left behind: {_ours(tag)}"
            time.sleep(0.3)
        assert not (multihost.STATE_DIR / f"{tag}.json").exists()
        leftover = [p for p in inside if multihost._alive(p)]
        assert not leftover, f"processes of the run still alive: {leftover}"
    finally:
        if run.poll() is None:
            run.kill()
        multihost.teardown(tag)


def _pids(tag: str, host: str = "") -> list[str]:
    return [p for ns in _ours(tag) if host in ns
            for p in multihost.sh("ip", "netns", "pids", ns, check=False).stdout.split()]


def test_clean_deletes_namespaces_whose_run_is_gone():
    tag = secrets.token_hex(3)
    for ns in multihost.namespaces_of(tag)[:2]:  # as a run killed before its guard started would leave them
        multihost.sh("ip", "netns", "add", ns)
    try:
        out = subprocess.run([sys.executable, str(SCRIPT), "clean"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and tag in json.loads(out.stdout)["cleaned"], out.stderr
        assert _ours(tag) == []
    finally:
        multihost.teardown(tag)
