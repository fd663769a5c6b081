"""The real-robot adapter process against the firmware in the emulator and a real site on loopback:
claim, drive, record, upload; a bump ends the episode as a collision; SIGKILL stops the motors."""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from cable import CabledRobot
from models import tiny_policy

from bus import client, keys, recording
from contracts.policy.geometry import OPENBOT
from fleet.testing import LocalSite, wait_until

REPO = Path(__file__).resolve().parents[2]
PASSWORD = "alice-password"


@pytest.fixture
def site(tmp_path):
    with LocalSite(tmp_path / "site") as s:
        yield s


def adapter(tmp_path: Path, site: LocalSite, robot: CabledRobot, script: list[dict], goal: str,
            episodes: int = 1, extra: tuple[str, ...] = ()) -> subprocess.Popen:
    (tmp_path / "pw").write_text(PASSWORD)
    (tmp_path / "operator.json").write_text(json.dumps(script))
    argv = [sys.executable, "-m", "robots.real", "--port", str(robot.path), "--user", "alice",
            "--password-file", str(tmp_path / "pw"), "--site-id", site.site.site_id, "--endpoint", site.endpoint(),
            "--pose", "none", "--operator", str(tmp_path / "operator.json"), "--auto", "--goal", goal,
            "--episodes", str(episodes), "--outbox", str(tmp_path / "outbox"), "--log-level", "INFO", *extra]
    return subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(proc: subprocess.Popen, timeout: float = 60) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"the adapter did not finish:\n{out}") from None
    assert proc.returncode == 0, out
    return out


def wait(pred, timeout=20.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.05)


def teleop_request(site: LocalSite) -> str:
    return site.gateway("request.create", {"policy": "teleop", "task": "drive ahead", "users": ["alice"],
                                           "episodes": 1})["request_id"]


def the_recording(alice, sha: str) -> dict[str, list[dict]]:
    data = client.fetch(alice, keys.user("alice", "recording", sha))
    out: dict[str, list[dict]] = {}
    for topic, _, msg in recording.messages(data):
        out.setdefault(topic, []).append(msg)
    return out


def test_claims_drives_to_the_goal_records_and_the_gateway_accepts(tmp_path, site, robot):
    alice = site.add_user("alice", PASSWORD)
    rid = teleop_request(site)
    proc = adapter(tmp_path, site, robot, [{"t": 0, "left": 0.6, "right": 0.6}], "2.2,0")
    out = finish(proc)
    assert "goal_reached" in out, out
    eps = client.as_user(alice, "alice", "episodes")
    assert len(eps) == 1 and eps[0]["accepted"], (eps, out)
    ep = eps[0]
    assert ep["request_id"] == rid and ep["stop_reason"] == "goal_reached" and ep["robot"] == "r1"
    rec = the_recording(alice, ep["sha"])
    assert len(rec["/controls"]) == ep["steps"] > 10
    assert all(c["left"] == pytest.approx(0.6) for c in rec["/controls"])
    last = rec["/pose"][-1]["pose"]["position"]
    assert last["x"] == pytest.approx(2.2, abs=0.3)
    assert rec["/odometry"][-1]["left_ticks"] > 100
    assert rec["/battery"][-1]["volts"] == pytest.approx(12.0, abs=0.3)
    assert rec["/sonar"][-1]["distance_cm"] == 300
    assert {t["source"] for t in rec["/tracking"]} == {"ekf"}
    assert rec["/episode/end"][0]["stop_reason"] == "goal_reached"
    assert site.gateway("request.list", {"status": "closed"})[0]["request_id"] == rid
    assert robot.emu.state()["drive"] == "0,0"


def test_a_bump_ends_the_episode_as_a_collision(tmp_path, site, robot):
    alice = site.add_user("alice", PASSWORD)
    teleop_request(site)
    proc = adapter(tmp_path, site, robot, [{"t": 0, "left": 0.4, "right": 0.4}], "20,0")
    wait(lambda: robot.emu.state()["drive"] == "102,102", what="the adapter to drive")
    time.sleep(0.5)
    robot.emu.ctl("bump cf")
    out = finish(proc)
    robot.emu.ctl("bump none")
    eps = client.as_user(alice, "alice", "episodes")
    assert [e["stop_reason"] for e in eps] == ["collision"], out
    assert eps[0]["accepted"]
    rec = the_recording(alice, eps[0]["sha"])
    assert rec["/bumper"][-1]["code"] == "cf"


def test_sigkill_of_the_adapter_lets_the_heartbeat_stop_the_motors(tmp_path, site, robot):
    site.add_user("alice", PASSWORD)
    teleop_request(site)
    proc = adapter(tmp_path, site, robot, [{"t": 0, "left": 0.5, "right": 0.5}], "50,0")
    try:
        wait(lambda: robot.emu.state()["drive"] == "128,128", what="the adapter to drive")
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        killed = time.monotonic()
        state = wait(lambda: (s := robot.emu.state())["drive"] == "0,0" and s, timeout=5, what="motors stopped")
        assert time.monotonic() - killed < 2.5, state
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def test_no_claim_while_the_robot_does_not_answer(tmp_path, site, robot):
    site.add_user("alice", PASSWORD)
    teleop_request(site)
    robot.pull()  # the cable out before the adapter starts
    proc = adapter(tmp_path, site, robot, [{"t": 0, "left": 0.6, "right": 0.6}], "2.2,0")
    try:
        time.sleep(4.0)  # the auto shell asks for requests every second once the robot answers
        assert site.gateway("request.list", {})[0]["free"] == 1
        robot.plug()
        out = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "goal_reached" in out, out


def test_sigterm_mid_drive_gives_the_claim_back_at_once(tmp_path, site, robot):
    site.add_user("alice", PASSWORD)
    rid = teleop_request(site)
    proc = adapter(tmp_path, site, robot, [{"t": 0, "left": 0.5, "right": 0.5}], "50,0")
    try:
        wait(lambda: robot.emu.state()["drive"] == "128,128", what="the adapter to drive")
        assert site.gateway("request.list", {})[0]["free"] == 0  # claimed
        proc.send_signal(signal.SIGTERM)
        out = finish(proc, 30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "giving back claim" in out
    (req,) = site.gateway("request.list", {})
    assert req["request_id"] == rid and req["free"] == 1, req  # not when its lease runs out


def test_pull_the_cable_mid_drive_discards_then_the_next_episode_is_accepted(tmp_path, site, robot):
    alice = site.add_user("alice", PASSWORD)
    rid = teleop_request(site)
    # Wheel-only tracking is lost after ~2 s without odometry: a loaded machine that stalls the
    # emulator that long must not fail a test of the cable (the log says when the odometry paused).
    proc = adapter(tmp_path, site, robot, [{"t": 0, "left": 0.6, "right": 0.6}], "2.2,0", episodes=2,
                   extra=("--std-bound", "3"))
    try:
        wait(lambda: robot.emu.state()["drive"] == "153,153", what="the adapter to drive")
        robot.pull()
        wait(lambda: robot.emu.state()["drive"] == "0,0", timeout=5, what="the heartbeat to stop the motors")
        time.sleep(1.0)
        robot.plug()
        out = finish(proc, timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "serial link was lost" in out, out
    eps = client.as_user(alice, "alice", "episodes")
    assert [(e["stop_reason"], e["accepted"]) for e in eps] == [("goal_reached", True)], out
    assert site.gateway("request.list", {"status": "closed"})[0]["request_id"] == rid


def test_policy_mode_runs_the_onnx_policy_under_the_dead_man(tmp_path, site, robot):
    alice = site.add_user("alice", PASSWORD)
    (tmp_path / "policies").mkdir()
    tiny_policy(tmp_path / "policies" / "v3.onnx")
    site.gateway("request.create", {"policy": "v3", "task": "auto", "users": ["alice"], "episodes": 1})
    # The dead-man is held for 1.5 s, then released: the drive stops as an operator release.
    script = [{"t": 0, "deadman": True}, {"t": 1.5, "deadman": False}]
    out = finish(adapter(tmp_path, site, robot, script, "5,0", extra=("--policy-dir", str(tmp_path / "policies"))))
    eps = client.as_user(alice, "alice", "episodes")
    assert [(e["mode"], e["policy_version"], e["stop_reason"], e["accepted"]) for e in eps] == [
        ("policy", "v3", "operator_release", True)], out
    rec = the_recording(alice, eps[0]["sha"])
    assert rec["/policy"] and rec["/policy"][0]["version"] == "v3"
    assert rec["/controls"][3]["left"] == pytest.approx(0.46, abs=0.05)
    assert robot.emu.state()["drive"] == "0,0"


def test_the_worker_at_the_console_claims_starts_and_keeps(tmp_path, site, robot):
    alice = site.add_user("alice", PASSWORD)
    rid = teleop_request(site)
    (tmp_path / "pw").write_text(PASSWORD)
    (tmp_path / "operator.json").write_text(json.dumps([{"t": 0, "left": 0.6, "right": 0.6}]))
    argv = [sys.executable, "-m", "robots.real", "--port", str(robot.path), "--user", "alice",
            "--password-file", str(tmp_path / "pw"), "--site-id", site.site.site_id, "--endpoint", site.endpoint(),
            "--pose", "none", "--operator", str(tmp_path / "operator.json"), "--episodes", "1",
            "--outbox", str(tmp_path / "outbox")]
    proc = subprocess.Popen(argv, cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()

    def say(cmd: str) -> None:
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()

    def saw(text: str) -> bool:
        return any(text in line for line in lines)

    try:
        say("requests")
        wait(lambda: saw(f"{rid}  teleop  1 free"), what="the request list")
        say("start 2.2,0")
        wait(lambda: saw("refused: claim a request first"), what="a refusal before the claim")
        say(f"claim {rid}")
        wait(lambda: saw("checks passed"), what="the checks")
        say("start 1.0,0")
        wait(lambda: saw("2.0 m"), what="the 2 m rule")
        say("start 2.2,0")
        wait(lambda: saw("review it"), what="the stop")
        say("keep")
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(lines)
    eps = client.as_user(alice, "alice", "episodes")
    assert [(e["stop_reason"], e["accepted"]) for e in eps] == [("goal_reached", True)], "".join(lines)


def test_the_console_quits_on_quit_and_at_the_end_of_its_input(tmp_path, site, robot):
    site.add_user("alice", PASSWORD)
    (tmp_path / "pw").write_text(PASSWORD)
    (tmp_path / "operator.json").write_text(json.dumps([{"t": 0, "left": 0, "right": 0}]))
    argv = [sys.executable, "-m", "robots.real", "--port", str(robot.path), "--user", "alice",
            "--password-file", str(tmp_path / "pw"), "--site-id", site.site.site_id, "--endpoint", site.endpoint(),
            "--pose", "none", "--operator", str(tmp_path / "operator.json"), "--outbox", str(tmp_path / "outbox")]
    for feed in ("quit\n", ""):
        done = subprocess.run(argv, cwd=REPO, input=feed, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stdout + done.stderr


class FakeVio:
    """A visual tracker for the emulated robot: integrates the harness's true wheel speeds and sends
    the pose over UDP at 20 Hz, until `stop_after_s`."""

    def __init__(self, robot: CabledRobot, port: int, stop_after_s: float):
        self.robot, self.port, self.stop_after_s = robot, port, stop_after_s
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        x = y = th = 0.0
        started = None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not self._stop.wait(0.05):
                left, right = (OPENBOT.rpm_to_mps(float(v)) for v in self.robot.emu.state()["rpm"].split(","))
                v, w = OPENBOT.wheels_to_twist(left, right)
                x, y, th = x + v * math.cos(th) * 0.05, y + v * math.sin(th) * 0.05, th + w * 0.05
                if v > 0 and started is None:
                    started = time.monotonic()
                if started is not None and time.monotonic() - started > self.stop_after_s:
                    continue
                s.sendto(json.dumps({"x": x, "y": y, "yaw": th}).encode(), ("127.0.0.1", self.port))
                self.sent += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


def test_visual_pose_then_its_loss_ends_an_automatic_drive_as_tracking_lost(tmp_path, site, robot):
    alice = site.add_user("alice", PASSWORD)
    (tmp_path / "policies").mkdir()
    tiny_policy(tmp_path / "policies" / "v3.onnx")
    site.gateway("request.create", {"policy": "v3", "task": "auto", "users": ["alice"], "episodes": 1})
    port = free_port_udp()
    vio = FakeVio(robot, port, stop_after_s=2.0)
    try:
        out = finish(adapter(tmp_path, site, robot, [{"t": 0, "deadman": True}], "30,0", extra=(
            "--policy-dir", str(tmp_path / "policies"), "--pose", f"udp:127.0.0.1:{port}", "--std-bound", "0.08")))
    finally:
        vio.close()
    assert vio.sent > 10
    eps = client.as_user(alice, "alice", "episodes")
    assert [(e["stop_reason"], e["accepted"]) for e in eps] == [("tracking_lost", True)], out
    tracking = the_recording(alice, eps[0]["sha"])["/tracking"]
    sources = [t["source"] for t in tracking]
    assert sources[0] == "visual" and sources[-1] == "ekf"
    # The covariance grows once the visual pose is gone.
    cov = [t["covariance"][0] + t["covariance"][4] for t in tracking]
    first_ekf = sources.index("ekf")
    assert cov[-1] > 3 * cov[first_ekf - 1]


def free_port_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
