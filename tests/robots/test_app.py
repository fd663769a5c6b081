"""The shared app loop (RobotApp) on a kinematic body: what a simulated robot plugs in, end to end
to a recording that the gateway's own check accepts. Also the checks, the policy runner, the camera
and the visual pose sources."""

from __future__ import annotations

import json
import math
import socket
import time
from pathlib import Path

import cv2
import msgpack
import numpy as np
import pytest
from models import flat_backbone, tiny_backbone_and_policy, tiny_policy

from bus import recording
from contracts.policy.geometry import OPENBOT, tick_delta
from robots.app import episode as E
from robots.app.checks import CheckInputs, companion_battery_percent, failed, run_checks
from robots.app.ekf import PoseEKF
from robots.app.interfaces import BodyReading, PoseSample
from robots.app.operator import ScriptedOperator
from robots.app.policy import PolicyDriver, PolicyRunner
from robots.app.runner import RobotApp
from robots.real.camera import OpenCvCamera
from robots.real.pose_source import UdpPoseSource, decode_pose

DT_NS = 100_000_000


class UnicycleBody:
    """A body that moves exactly as commanded: the smallest `Body` (a sim robot wraps its env so)."""

    def __init__(self) -> None:
        self.pose = [0.0, 0.0, 0.0]
        self.cmd = (0.0, 0.0)
        self.bump_at_x: float | None = None
        self.drives: list[tuple[float, float]] = []

    def read(self) -> BodyReading:
        vl, vr = (c * OPENBOT.max_speed_mps for c in self.cmd)
        v, w = OPENBOT.wheels_to_twist(vl, vr)
        x, y, th = self.pose
        self.pose = [x + v * math.cos(th) * 0.1, y + v * math.sin(th) * 0.1, th + w * 0.1]
        bump = "cf" if self.bump_at_x is not None and self.pose[0] >= self.bump_at_x else None
        return BodyReading(True, (vl, vr), sonar_cm=120.0, bump=bump, volts=11.8, gyro=(0.0, 0.0, w))

    def drive(self, left: float, right: float) -> None:
        self.cmd = (left, right)
        self.drives.append(self.cmd)


class TrackerOf:
    """The body's true pose as the visual tracker would send it."""

    def __init__(self, body: UnicycleBody, lost_after_s: float | None = None, lifted_after_s: float | None = None):
        self.body, self.lost_after_s, self.lifted_after_s, self.t = body, lost_after_s, lifted_after_s, 0

    def latest(self) -> PoseSample | None:
        self.t += 1
        if self.lost_after_s is not None and self.t * 0.1 > self.lost_after_s:
            return None
        x, y, th = self.body.pose
        lifted = self.lifted_after_s is not None and self.t * 0.1 > self.lifted_after_s
        return PoseSample(self.t, x, y, th, z=0.3 if lifted else 0.0)

    def close(self) -> None:
        pass


def run_episode(app: RobotApp, goal=(2.5, 0.0), policy="teleop", max_steps=400) -> E.Episode:
    t = 1_700_000_000_000_000_000
    app.tick(t)
    app.begin("req", "alice/c1", policy, "t")
    app.check(network_ok=True)
    assert app.ep.phase == E.Phase.ARMED, app.ep.failed_checks
    app.start(goal, t)
    for _ in range(max_steps):
        t += DT_NS
        if app.tick(t).phase != E.Phase.DRIVING:
            break
    return app.ep


def test_teleop_episode_records_what_the_gateway_accepts():
    body = UnicycleBody()
    op = ScriptedOperator([(0.0, E.OperatorInput(left=0.7, right=0.7))])
    app = RobotApp("alice", "r1", body, op, TrackerOf(body))
    ep = run_episode(app)
    assert ep.stop_reason == "goal_reached"
    data = app.review(keep=True)
    insp = recording.inspect(data)
    assert insp.rejection is None
    assert insp.meta.steps == insp.message_counts["/controls"] > 10
    assert insp.meta.stop_reason == "goal_reached" and insp.meta.start_goal_m == pytest.approx(2.5)
    assert {"/pose", "/tracking", "/sonar", "/battery", "/imu", "/goal"} <= set(insp.message_counts)
    tracking = [m for _, _, m in recording.messages(data, ["/tracking"])]
    assert {t["source"] for t in tracking} == {"visual"} and len(tracking[0]["covariance"]) == 9
    assert body.drives[-1] == (0.0, 0.0)


def test_a_bump_stops_and_tracking_loss_in_teleop_is_discarded():
    body = UnicycleBody()
    body.bump_at_x = 1.0
    app = RobotApp("alice", "r1", body, ScriptedOperator([(0.0, E.OperatorInput(left=0.5, right=0.5))]),
                   TrackerOf(body))
    assert run_episode(app).stop_reason == "collision"
    assert body.drives[-1] == (0.0, 0.0)
    bumps = [m for _, _, m in recording.messages(app.review(True), ["/bumper"])]
    assert bumps[-1]["code"] == "cf"

    body = UnicycleBody()
    app = RobotApp("alice", "r1", body, ScriptedOperator([(0.0, E.OperatorInput(left=0.6, right=0.4))]),
                   TrackerOf(body, lost_after_s=1.0), ekf=PoseEKF(std_bound_m=0.1))
    ep = run_episode(app, goal=(20.0, 0.0))
    assert ep.stop_reason == "tracking_lost" and not ep.uploadable
    assert app.review(keep=False) is None and app.ep.phase == E.Phase.DISCARDED


def test_policy_runner_names_and_errors(tmp_path):
    runner = PolicyRunner(tiny_policy(tmp_path / "p.onnx"))
    obs = np.zeros((1, 10))
    obs[0, 8] = 5.0
    out = runner.run(obs=obs)
    assert out["wheels"].shape == (1, 2) and out["wheels"][0, 0] == pytest.approx(math.tanh(0.5), abs=1e-6)
    assert runner.metadata["history"] == "5"
    with pytest.raises(ValueError, match="missing"):
        runner.run(observation=obs)
    with pytest.raises(ValueError, match="cannot load"):
        PolicyRunner(tmp_path / "nope.onnx")


def test_policy_observation_is_the_learners_history(tmp_path):
    driver = PolicyDriver(PolicyRunner(tiny_policy(tmp_path / "v3.onnx")), "v3")
    goal = (7.0 * math.cos(0.1), 7.0 * math.sin(0.1))
    driver.reset(goal)
    first = driver.observe((0.0, 0.0, 0.0), goal, None)
    assert first.tolist() == pytest.approx([5.0, 0.1] * 5)  # clipped, and the first frame fills the history
    # 3 m on, turned left by 0.3 rad: the goal is 4 m away, 0.2 rad to the right
    ahead = (goal[0] - 4.0 * math.cos(0.1), goal[1] - 4.0 * math.sin(0.1))
    second = driver.observe((*ahead, 0.3), goal, None)
    assert second.tolist() == pytest.approx([5.0, 0.1] * 4 + [4.0, -0.2])
    assert driver.act(second) == pytest.approx((math.tanh(0.4), math.tanh(0.4)), abs=1e-6)
    driver.reset((3.0, 0.0))
    assert driver.observe((0.0, 0.0, 0.0), (3.0, 0.0), None).tolist() == pytest.approx([3.0, 0.0] * 5)


def test_policy_mode_drives_only_under_the_dead_man(tmp_path):
    driver = PolicyDriver(PolicyRunner(tiny_policy(tmp_path / "v3.onnx")), "v3")
    body = UnicycleBody()
    # The dead-man is held for 2 s, then released.
    op = ScriptedOperator([(0.0, E.OperatorInput(deadman=True)), (2.0, E.OperatorInput(deadman=False))])
    app = RobotApp("alice", "r1", body, op, TrackerOf(body), policies={"v3": driver})
    ep = run_episode(app, goal=(5.0, 0.0), policy="v3")
    assert ep.mode == "policy" and ep.stop_reason == "operator_release"
    assert body.drives[-1] == (0.0, 0.0) and body.pose[0] > 0.3
    data = app.review(keep=True)
    steps = [m for _, _, m in recording.messages(data, ["/policy"])]
    assert steps and all(s["version"] == "v3" and len(s["observation"]) == 10 for s in steps)
    assert recording.inspect(data).meta.policy_version == "v3"
    with pytest.raises(E.Refused, match="no policy"):
        RobotApp("alice", "r1", UnicycleBody(), op).begin("r", "c", "v9", "t")


def test_checks_name_each_failure():
    ok = CheckInputs(True, 11.9, False, True, True, None)
    assert failed(run_checks(ok)) == ()
    bad = CheckInputs(False, 1.0, False, False, False, 10.0)
    results = {r.name: r for r in run_checks(bad)}
    assert failed(list(results.values())) == ("robot", "network", "controller", "robot_battery", "phone_battery")
    assert "USB power" in results["robot_battery"].message
    low = run_checks(CheckInputs(True, 9.2, True, True, True, None))
    assert failed(low) == ("robot_battery",)


def test_companion_battery_from_sysfs(tmp_path):
    bat = tmp_path / "BAT0"
    bat.mkdir()
    (bat / "type").write_text("Battery\n")
    (bat / "status").write_text("Discharging\n")
    (bat / "capacity").write_text("42\n")
    assert companion_battery_percent(tmp_path) == 42.0
    (bat / "status").write_text("Charging\n")
    assert companion_battery_percent(tmp_path) is None


def test_camera_from_a_video_file_is_rate_limited(tmp_path):
    path = str(tmp_path / "v.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for i in range(5):
        w.write(np.full((48, 64, 3), i * 40, np.uint8))
    w.release()
    cam = OpenCvCamera(path, max_fps=10)
    frames = [cam.grab(i * 20_000_000) for i in range(50)]  # 1 s polled at 50 Hz
    got = [f for f in frames if f is not None]
    assert 9 <= len(got) <= 10
    assert cv2.imdecode(np.frombuffer(got[0], np.uint8), cv2.IMREAD_COLOR).shape == (240, 320, 3)
    cam.close()
    with pytest.raises(ValueError, match="cannot open camera"):
        OpenCvCamera(str(tmp_path / "missing.mp4"))


def test_pose_messages_json_msgpack_quaternion_and_junk():
    assert decode_pose(b'{"x": 1, "y": 2, "yaw": 0.5}', 7) == PoseSample(7, 1.0, 2.0, 0.5)
    q = [0.0, 0.0, math.sin(0.25), math.cos(0.25)]
    s = decode_pose(msgpack.packb({"t_ns": 3, "x": 0, "y": 0, "z": 0.2, "q": q, "tracking": False}), 0)
    assert s.yaw == pytest.approx(0.5) and s.z == 0.2 and not s.tracking and s.t_ns == 3
    for junk in (b"", b"{", b'{"x": 1}', b'{"x": "nan", "y": 0, "yaw": 0}', b"\xc1"):
        assert decode_pose(junk, 0) is None


def test_udp_pose_source_keeps_the_latest():
    src = UdpPoseSource("127.0.0.1", 0)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for i in range(3):
                s.sendto(json.dumps({"x": i, "y": 0, "yaw": 0}).encode(), src.address)
            s.sendto(b"junk", src.address)
        deadline = time.monotonic() + 5
        while src.received + src.malformed < 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert src.latest().x == 2.0 and src.malformed == 1
        assert src.latest() is None
    finally:
        src.close()


def test_tick_delta_across_the_wrap():
    assert tick_delta(5, (1 << 32) - 3) == 8
    assert tick_delta((1 << 32) - 3, 5) == -8
    assert OPENBOT.duty(0.5) == 128 and OPENBOT.duty(-2) == -255


def test_policy_with_a_perception_backbone(tmp_path):
    policy, backbone = tiny_backbone_and_policy(tmp_path)
    driver = PolicyDriver(PolicyRunner(policy), "v1", PolicyRunner(backbone))
    obs = driver.observe((0.0, 0.0, 0.0), (3.0, 0.0), np.full((8, 8, 3), 0.5, np.float32))
    assert obs.tolist() == pytest.approx([3.0, 0.0, 0.5])
    assert driver.act(obs) == pytest.approx((0.5, -0.5))
    with pytest.raises(ValueError, match="needs camera frames"):
        driver.observe((0.0, 0.0, 0.0), (3.0, 0.0), None)
    with pytest.raises(ValueError, match="perception backbone"):
        PolicyDriver(PolicyRunner(policy), "v1")
    with pytest.raises(ValueError, match="must take `obs`"):
        PolicyDriver(PolicyRunner(backbone), "v1")


def test_a_lifted_robot_is_discarded():
    body = UnicycleBody()
    app = RobotApp("alice", "r1", body, ScriptedOperator([(0.0, E.OperatorInput(left=0.5, right=0.5))]),
                   TrackerOf(body, lifted_after_s=1.0))
    ep = run_episode(app, goal=(20.0, 0.0))
    assert ep.phase == E.Phase.DISCARDED and "picked up" in ep.discard_reason
    assert body.drives[-1] == (0.0, 0.0)


SHIPPED = Path(__file__).resolve().parents[2] / "services" / "learner" / "pretrained" / "policy.onnx"


@pytest.mark.skipif(not SHIPPED.exists(), reason="the learner ships no pretrained policy here")
def test_the_learners_shipped_policy_runs_with_a_backbone(tmp_path):
    policy = PolicyRunner(SHIPPED)
    features = int(policy.metadata["obs_features"])
    driver = PolicyDriver(policy, policy.metadata.get("version", "shipped"),
                          PolicyRunner(flat_backbone(tmp_path / "b.onnx", features)))
    image = np.ones((48, 64, 3), np.float32)  # "no floor boundary in sight" (1 = no floor visible)
    obs = driver.observe((0.0, 0.0, 0.0), (3.0, 0.0), image)
    assert obs.shape == (driver.spec.dim,)
    left, right = driver.act(obs)
    assert -1 <= left <= 1 and -1 <= right <= 1


@pytest.mark.skipif(not SHIPPED.exists(), reason="the learner ships no pretrained policy here")
def test_a_policy_with_waypoints_aims_round_what_its_map_saw(tmp_path):
    policy = PolicyRunner(SHIPPED)
    features = int(policy.metadata["obs_features"])
    boundary = np.full(features, 0.5, np.float32)  # the horizon in every column: open floor
    driver = PolicyDriver(policy, "v", features=lambda: boundary, waypoints=True)
    goal = (3.0, 0.0)
    driver.reset(goal)
    assert driver.observe((0.0, 0.0, 0.0), goal, None)[:2].tolist() == pytest.approx([3.0, 0.0])  # nothing seen
    boundary[:] = 1.0  # no floor in any column: something right in front
    obs = driver.observe((0.0, 0.0, 0.0), goal, None)
    assert abs(obs[-(2 + features) + 1]) > 0.3, "the waypoint is off to a side of what is in front"
    driver.reset(goal)  # a new episode: a new map
    boundary[:] = 0.5
    assert driver.observe((0.0, 0.0, 0.0), goal, None)[-(2 + features):][:2].tolist() == pytest.approx([3.0, 0.0])
    with pytest.raises(ValueError, match="waypoints"):
        PolicyDriver(PolicyRunner(tiny_policy(tmp_path / "rays.onnx", kind="rays")), "r", waypoints=True)


@pytest.mark.skipif(not SHIPPED.exists(), reason="the learner ships no pretrained policy here")
@pytest.mark.parametrize("toward", ["goal", "waypoints"])
def test_a_policy_drives_toward_waypoints_as_it_was_trained_unless_told(tmp_path, toward):
    import onnx

    def shipped_toward(value: str) -> PolicyRunner:
        model = onnx.load(str(SHIPPED))
        kept = [p for p in model.metadata_props if p.key != "obs_toward"]
        del model.metadata_props[:]
        model.metadata_props.extend(kept)
        model.metadata_props.add(key="obs_toward", value=value)
        onnx.save(model, str(tmp_path / f"{value}.onnx"))
        return PolicyRunner(tmp_path / f"{value}.onnx")

    policy = shipped_toward(toward)
    boundary = np.ones(int(policy.metadata["obs_features"]), np.float32)  # something right in front

    def goal_angle(waypoints: bool | None) -> float:
        driver = PolicyDriver(policy, "v", features=lambda: boundary, waypoints=waypoints)
        driver.reset((3.0, 0.0))
        return float(driver.observe((0.0, 0.0, 0.0), (3.0, 0.0), None)[driver.spec.angle_index])

    assert (abs(goal_angle(None)) > 0.3) == (toward == "waypoints"), "unset: as its metadata says"
    assert goal_angle(False) == 0.0 and abs(goal_angle(True)) > 0.3, "told: as told"
    with pytest.raises(ValueError, match="unreadable observation metadata"):
        PolicyDriver(shipped_toward("sideways"), "v", features=lambda: boundary)


def test_the_serial_robot_loads_waypoints_for_the_policies_that_read_the_boundary(tmp_path):
    from robots.real.adapter import load_policies

    tiny_policy(tmp_path / "b1.onnx")
    tiny_policy(tmp_path / "r1.onnx", kind="rays")
    drivers = load_policies(tmp_path, True)
    assert drivers["b1"].guided and not drivers["r1"].guided
    assert not any(d.guided for d in load_policies(tmp_path).values())  # as they were trained: toward the goal
