"""The app's control loop for one robot: sense, estimate, decide, actuate, record; one `tick` per step.

Shared by the real robot (robots/real/adapter.py calls `tick` at 10 Hz) and the simulated fleet (a
process steps many `RobotApp`s, one per simulated robot, with the sim's time). Everything robot
specific sits behind the interfaces of robots/app/interfaces.py; the rules are in episode.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from robots.app import episode as E
from robots.app.checks import CheckInputs, CheckResult, companion_battery_percent, failed, run_checks
from robots.app.ekf import Estimate, PoseEKF, wrap
from robots.app.interfaces import Body, BodyReading, Camera, Operator, PoseSample, PoseSource
from robots.app.policy import PolicyDriver
from robots.app.recorder import Recorder


@dataclass
class Relative:
    """The estimate relative to the start pose, in the start frame."""

    x: float
    y: float
    yaw: float


class RobotApp:
    def __init__(self, user: str, robot: str, body: Body, operator: Operator, pose: PoseSource | None = None,
                 camera: Camera | None = None, policies: dict[str, PolicyDriver] | None = None,
                 ekf: PoseEKF | None = None, pickup_z_m: float = 0.10, episode: E.Episode | None = None):
        """policies: version -> driver, for the requests that name a policy version."""
        self.user, self.robot = user, robot
        self.body, self.operator, self.pose, self.camera = body, operator, pose, camera
        self.policies = policies or {}
        self.ekf = ekf or PoseEKF()
        self.pickup_z_m = pickup_z_m
        self.ep = episode or E.Episode()
        self.recorder: Recorder | None = None
        self.reading = BodyReading(connected=False)
        self.estimate: Estimate | None = None
        self.operator_input = E.OperatorInput(alive=False)
        self._last_ns: int | None = None
        self._start: tuple[float, float, float, float] | None = None  # x, y, yaw, z in the tracker's frame
        self._z = 0.0
        self._image: np.ndarray | None = None

    # ---- the flow around a drive ----
    def begin(self, request_id: str, claim_id: str, policy: str, task: str) -> None:
        if policy != "teleop" and policy not in self.policies:
            raise E.Refused(f"this robot has no policy {policy!r}; load it (--policy-dir) or pick a teleop request")
        self.ep = E.claimed(self.ep, request_id, claim_id, policy, task)

    def check(self, network_ok: bool) -> list[CheckResult]:
        r = self.reading
        results = run_checks(CheckInputs(r.connected, r.volts, r.low_battery, network_ok, self.operator_input.alive,
                                         companion_battery_percent()))
        self.ep = E.checked(self.ep, failed(results))
        return results

    def start(self, goal: tuple[float, float], now_ns: int) -> None:
        """Start driving toward `goal`, in metres relative to the robot's pose now (x ahead, y left)."""
        est = self.estimate or self.ekf.estimate()
        self.ep = E.start(self.ep, goal, now_ns, picked_up=False)
        if self.pose is None:
            # Wheel odometry only: the start defines the frame, so the uncertainty that piled up
            # before it (idle drift, a reconnect) says nothing about this episode.
            self.ekf.reset(est.x, est.y, est.theta)
            est = self.ekf.estimate()
        self._start = (est.x, est.y, est.theta, self._z)
        self.recorder = Recorder(self.user, self.robot, self.ep, now_ns)
        if self.ep.mode == "policy":
            self.policies[self.ep.policy_version].reset(self.ep.goal)
        begin = getattr(self.operator, "begin", None)
        if begin is not None:
            begin(now_ns)

    def review(self, keep: bool, stop_reason: str | None = None) -> bytes | None:
        """The recording's bytes when kept; None when discarded."""
        self.ep = E.review(self.ep, keep, stop_reason)
        rec, self.recorder = self.recorder, None
        if self.ep.phase != E.Phase.REVIEWED or rec is None:
            return None
        return rec.finish(self.ep)

    def uploaded(self) -> None:
        self.ep = E.uploaded(self.ep)

    # ---- one step ----
    def relative(self) -> Relative:
        est = self.estimate or self.ekf.estimate()
        x0, y0, th0, _ = self._start or (est.x, est.y, est.theta, 0.0)
        dx, dy = est.x - x0, est.y - y0
        c, s = math.cos(th0), math.sin(th0)
        return Relative(c * dx + s * dy, -s * dx + c * dy, wrap(est.theta - th0))

    def tick(self, now_ns: int) -> E.Episode:
        dt = 0.0 if self._last_ns is None else (now_ns - self._last_ns) / 1e9
        self._last_ns = now_ns
        self.reading = self.body.read()
        self.operator_input = self.operator.read(now_ns)
        sample = self.pose.latest() if self.pose is not None else None
        self._estimate(dt, sample)
        jpeg = self.camera.grab(now_ns) if self.camera is not None else None
        if self.ep.phase != E.Phase.DRIVING:
            self.body.drive(0.0, 0.0)
            return self.ep
        self._drive_step(now_ns, jpeg)
        return self.ep

    def _estimate(self, dt: float, sample: PoseSample | None) -> None:
        r = self.reading
        gyro = r.gyro[2] if r.gyro is not None else (sample.gyro_z if sample is not None else None)
        pose = None
        if sample is not None:
            self._z = sample.z
            if sample.tracking:
                pose = (sample.x, sample.y, sample.yaw)
        if dt > 0 or pose is not None:
            self.ekf.step(dt, r.wheel_speeds, gyro, pose)
        self.estimate = self.ekf.estimate()

    def _drive_step(self, now_ns: int, jpeg: bytes | None) -> None:
        assert self.recorder is not None and self.estimate is not None and self._start is not None
        rel = self.relative()
        op = self.operator_input
        policy_step = None
        if self.ep.mode == "policy":
            driver = self.policies[self.ep.policy_version]
            if jpeg is not None and driver.reads_backbone:
                # OpenCV decodes to BGR; the backbone reads RGB
                bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                self._image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255
            obs = driver.observe((rel.x, rel.y, rel.yaw), self.ep.goal, self._image)
            command = driver.act(obs)
            policy_step = (obs, command, driver.version, "waypoints" if driver.guided else "goal",
                           driver.backbone_version if driver.reads_backbone else "")
        else:
            command = (op.left, op.right)
        picked_up = self._z - self._start[3] > self.pickup_z_m
        self.ep, applied = E.step(self.ep, E.StepInputs(
            now_ns, (rel.x, rel.y), op, command, bumped=self.reading.bump is not None,
            tracking_lost=self.estimate.tracking_lost, picked_up=picked_up, robot_connected=self.reading.connected))
        self.body.drive(*applied)
        # The stopping step is recorded too (its pose decides the learner's reward, its bump the stop),
        # only without controls: nothing was driven in it.
        rec, est = self.recorder, self.estimate
        if jpeg is not None:
            rec.frame(now_ns, jpeg)
        rec.pose(now_ns, (rel.x, rel.y, rel.yaw), est.source, not est.tracking_lost, est.covariance)
        rec.sensors(now_ns, self.reading)
        if self.ep.phase == E.Phase.DRIVING:
            rec.controls(now_ns, *applied)
            if policy_step is not None:
                rec.policy_step(now_ns, *policy_step)
