"""Simulated robots on a real site (fleet up in a subprocess, `python -m robots.sim` in another): a request
reaches them and the recordings are accepted; a published and promoted policy is what they run; in backbone mode
they drive with the live perception version and switch to a new one from their next episode; a process
killed mid-episode loses nothing acknowledged; a process started while the site is down uploads later."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

from bus import client, keys, recording
from fleet.testing import LocalSite, LoggedProcess, free_port, wait_until

PASSWORD = "alice-password"
ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "services" / "learner" / "pretrained" / "policy.onnx"
BACKBONE = ROOT / "services" / "perception" / "pretrained" / "backbone.onnx"
POLICY_SPEC = {"inputs": {"obs": {"shape": ["N", 170], "dtype": "float32"}},
               "outputs": {"wheels": {"shape": ["N", 2], "dtype": "float32"}}}


def wait(pred, timeout=40.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.2)


class SimProcess(LoggedProcess):
    """`python -m robots.sim` as the demo starts it; its log goes to a file beside the data."""

    def __init__(self, data: Path, *extra: str, robots: int = 2):
        workers = data.parent / "workers.json"
        workers.write_text(json.dumps({"alice": PASSWORD}))
        super().__init__(data.parent / f"sim-{time.monotonic_ns()}.log", [
            "-m", "robots.sim", "--data", str(data), "--workers", str(workers), "--robots-per-user", str(robots),
            "--max-duration", "20", *extra])


def accepted(site: LocalSite) -> list[dict]:
    return [e for e in site.gateway("episodes", {"user": "alice"}) if e["accepted"]]


def outbox_items(data: Path) -> set[str]:
    return {p.stem for p in (data / "robots" / "alice").glob("*/outbox/*.json")}


def request(site: LocalSite, rid: str) -> dict:
    return next(r for r in site.gateway("request.list", {}) if r["request_id"] == rid)


def test_a_teleop_request_reaches_sim_robots_and_their_recordings_are_accepted(tmp_path):
    data = tmp_path / "site"
    with LocalSite(data) as site:
        site.add_user("alice", PASSWORD)
        sim = SimProcess(data, "--max-episodes", "1")
        try:
            wait(lambda: len(list(site.admin().liveliness().get(keys.live("robot", "alice/**"), timeout=1))) == 2,
                 what="both robots present")
            rid = site.gateway("request.create", {"policy": "teleop", "task": "drive to the goal",
                                                  "users": ["alice"], "episodes": 2})["request_id"]
            assert sim.proc.wait(40) == 0, sim.text()
        finally:
            sim.stop()
        eps = accepted(site)
        assert sorted(e["robot"] for e in eps) == ["alice-r0", "alice-r1"]
        assert {e["request_id"] for e in eps} == {rid} and {e["mode"] for e in eps} == {"teleop"}
        assert request(site, rid)["status"] == "closed"
        assert outbox_items(data) == set()
        assert "done: 2 recordings" in sim.text()


def test_the_robots_run_a_version_promoted_while_they_are_up(tmp_path):
    data = tmp_path / "site"
    with LocalSite(data) as site:
        alice = site.add_user("alice", PASSWORD)
        sim = SimProcess(data, "--max-episodes", "1")
        try:
            wait(lambda: len(list(site.admin().liveliness().get(keys.live("robot", "alice/**"), timeout=1))) == 2,
                 what="both robots present")
            v = client.call(site.admin(), keys.command("registry", "publish"),
                            {"kind": "control", "spec": POLICY_SPEC, "promote": True}, bulk=POLICY.read_bytes(),
                            retry_s=10)
            rid = site.gateway("request.create", {"policy": v["version"], "task": "drive to the goal",
                                                  "users": ["alice"], "episodes": 2})["request_id"]
            assert sim.proc.wait(50) == 0, sim.text()
        finally:
            sim.stop()
        eps = accepted(site)
        assert len(eps) == 2 and {e["request_id"] for e in eps} == {rid}
        assert {e["policy_version"] for e in eps} == {v["version"]} and {e["mode"] for e in eps} == {"policy"}
        data_ = client.fetch(alice, keys.user("alice", "recording", eps[0]["sha"]))
        steps = [m for _, _, m in recording.messages(data_, ["/policy"])]
        assert steps and {s["version"] for s in steps} == {v["version"]}
        assert f"registry: {v['version']} is live" in sim.text()  # heard in real time (watch_live)
        assert len(list((data / "robots" / "models").glob("*.onnx"))) == 1  # fetched once per process


def backbone_variant(note: str) -> bytes:
    """The shipped backbone with one more metadata entry: the same network, another model (another hash)."""
    import onnx

    m = onnx.load(str(BACKBONE))
    m.metadata_props.add(key="note", value=note)
    return m.SerializeToString()


def backbones_of(alice, ep: dict) -> set[str]:
    data = client.fetch(alice, keys.user("alice", "recording", ep["sha"]))
    return {m.get("backbone", "") for _, _, m in recording.messages(data, ["/policy"])}


def test_in_backbone_mode_the_robots_switch_to_a_newly_promoted_perception_version(tmp_path):
    from services.perception.fleet_data import publish

    data = tmp_path / "site"
    with LocalSite(data) as site:
        alice = site.add_user("alice", PASSWORD)
        admin = site.admin()
        control = client.call(admin, keys.command("registry", "publish"),
                              {"kind": "control", "spec": POLICY_SPEC, "promote": True}, bulk=POLICY.read_bytes(),
                              retry_s=10)["version"]
        first = publish(admin, BACKBONE.read_bytes(), {"miou": 0.9}, promote=True)["version"]
        sim = SimProcess(data, "--perception", "backbone", "--max-episodes", "2", robots=1)
        try:
            def one_episode() -> None:
                site.gateway("request.create", {"policy": control, "task": "drive to the goal", "users": ["alice"],
                                                "episodes": 1})

            one_episode()
            wait(lambda: len(accepted(site)) == 1, timeout=60, what="the first episode accepted")
            second = publish(admin, backbone_variant("v2"), {"miou": 0.91}, parent=first, promote=True)["version"]
            wait(lambda: f"policy {second} loaded" in sim.text(), what="the new backbone heard and loaded")
            one_episode()
            assert sim.proc.wait(60) == 0, sim.text()
        finally:
            sim.stop()
        eps = sorted(accepted(site), key=lambda e: e["time_ns"])
        assert [e["policy_version"] for e in eps] == [control, control]
        assert [backbones_of(alice, e) for e in eps] == [{first}, {second}]
        assert f"registry: {second} is live" in sim.text() and f"(boundary from {second})" in sim.text()


def test_a_robot_killed_mid_episode_loses_nothing_acknowledged(tmp_path):
    data = tmp_path / "site"
    with LocalSite(data) as site:
        site.add_user("alice", PASSWORD)
        rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"], "episodes": 6,
                                              "lease_s": 3.0})["request_id"]
        sim = SimProcess(data, "--speed", "20")
        try:
            wait(lambda: accepted(site), what="a first accepted recording")
            # a robot is mid-episode (or its upload in flight); under load its next claim can take a moment
            wait(lambda: request(site, rid)["claims"] >= 1, timeout=20, what="a robot on a claim")
            sim.stop(signal.SIGKILL)
        finally:
            sim.stop(signal.SIGKILL)
        before = {e["sha"] for e in accepted(site)}
        queued = outbox_items(data)
        sim = SimProcess(data, "--speed", "20")
        try:
            wait(lambda: request(site, rid)["status"] == "closed", timeout=50, what="the request filled")
            wait(lambda: not outbox_items(data), what="the outboxes drained")
        finally:
            assert sim.stop() == 0
        after = [e["sha"] for e in accepted(site)]
        assert len(after) == len(set(after)) == 6  # nothing twice
        # Nothing lost: a recording left in an outbox is stored when the robot is back, accepted, or
        # rejected as late when its claim lapsed in the meantime and the others filled the request.
        stored = {e["sha"]: e for e in site.gateway("episodes", {"user": "alice"})}
        assert before <= set(after) and queued <= set(stored)
        assert all(stored[sha]["accepted"] or stored[sha]["reason"].startswith("late:") for sha in queued)
        assert not list((data / "robots" / "alice").glob("*/outbox/failed/*"))


def test_a_robot_started_while_the_site_is_down_uploads_later(tmp_path):
    data, port = tmp_path / "site", free_port()
    site = LocalSite(data, port=port)
    site.start()
    try:
        site.add_user("alice", PASSWORD)
        rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"], "episodes": 2,
                                              "lease_s": 600.0})["request_id"]
        sim = SimProcess(data, "--speed", "2", "--max-episodes", "1")
        try:
            wait(lambda: request(site, rid)["claims"] == 2, what="both robots driving")
            site.stop()  # the bus goes down mid-episode: the recordings go to the outboxes
            wait(lambda: len(outbox_items(data)) == 2, what="two recordings in the outboxes")
        finally:
            assert sim.stop() == 0
        queued = outbox_items(data)
        sim = SimProcess(data, "--max-episodes", "1")  # started with no router to reach
        try:
            time.sleep(2.0)
            assert sim.proc.poll() is None and outbox_items(data) == queued
            site.start()
            wait(lambda: not outbox_items(data), what="the uploads from the outboxes")
            eps = accepted(site)
            assert sorted(e["sha"] for e in eps) == sorted(queued)  # each accepted once
            assert request(site, rid)["status"] == "closed"
        finally:
            assert sim.stop() == 0
    finally:
        site.stop()
