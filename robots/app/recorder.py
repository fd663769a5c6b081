"""Builds one episode's recording (bus/recording.py's MCAP format, which the gateway validates)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from bus.recording import EpisodeMeta, RecordingWriter, depth_msg, jpeg_msg, pose_msg, stamp
from robots.app.episode import Episode
from robots.app.interfaces import BodyReading

if TYPE_CHECKING:
    import numpy as np


class Recorder:
    """One per episode. Poses are relative to the start, in the start frame; the goal too."""

    def __init__(self, user: str, robot: str, ep: Episode, t0_ns: int):
        self.user = user
        self.robot = robot
        self.w = RecordingWriter()
        self.steps = 0
        self.w.add("/goal", t0_ns, pose_msg(t0_ns, ep.goal[0], ep.goal[1], 0.0))

    def frame(self, t_ns: int, jpeg: bytes) -> None:
        self.w.add("/camera/image", t_ns, jpeg_msg(t_ns, jpeg))

    def depth(self, t_ns: int, depth_m: np.ndarray, encoding: str = "16UC1") -> None:
        """The depth image (h, w) in metres taken with the frame of `t_ns` (record it at the frame's time:
        the labeler pairs them within 50 ms); `16UC1` millimetres as a phone's depth API gives it, or `32FC1`."""
        self.w.add("/camera/depth", t_ns, depth_msg(t_ns, depth_m, encoding))

    def pose(self, t_ns: int, pose: tuple[float, float, float], source: str, tracking_ok: bool,
             covariance: Sequence[float]) -> None:
        """The pose estimate relative to the start, its source (visual or ekf) and its covariance."""
        self.w.add("/pose", t_ns, pose_msg(t_ns, *pose))
        self.w.add("/tracking", t_ns, {"timestamp": stamp(t_ns), "source": source, "ok": tracking_ok,
                                       "covariance": [float(c) for c in covariance]})

    def controls(self, t_ns: int, left: float, right: float) -> None:
        """The wheel commands of one driving step; their count is the episode's step count."""
        self.w.add("/controls", t_ns, {"timestamp": stamp(t_ns), "left": left, "right": right})
        self.steps += 1

    def sensors(self, t_ns: int, body: BodyReading) -> None:
        ts = stamp(t_ns)
        if body.rpm is not None or body.ticks is not None:
            rpm = body.rpm or (0.0, 0.0)
            ticks = body.ticks or (0, 0)
            self.w.add("/odometry", t_ns, {"timestamp": ts, "left_rpm": rpm[0], "right_rpm": rpm[1],
                                           "left_ticks": ticks[0], "right_ticks": ticks[1]})
        if body.sonar_cm is not None:
            self.w.add("/sonar", t_ns, {"timestamp": ts, "distance_cm": body.sonar_cm})
        if body.bump is not None:
            self.w.add("/bumper", t_ns, {"timestamp": ts, "code": body.bump})
        if body.volts is not None:
            self.w.add("/battery", t_ns, {"timestamp": ts, "volts": body.volts})
        if body.gyro is not None or body.accel is not None:
            self.w.add("/imu", t_ns, {"timestamp": ts, "gyro": list(body.gyro or ()), "accel": list(body.accel or ())})

    def policy_step(self, t_ns: int, observation: Sequence[float], action: Sequence[float], version: str,
                    toward: str, backbone: str = "") -> None:
        """One step of policy mode; `toward`: what its goal features pointed at (goal | waypoints, the
        learner's ObsSpec.toward); `backbone`: the perception version whose features it read, if one did."""
        msg = {"timestamp": stamp(t_ns), "observation": [float(o) for o in observation],
               "action": [float(a) for a in action], "version": version, "toward": toward}
        self.w.add("/policy", t_ns, {**msg, "backbone": backbone} if backbone else msg)

    def finish(self, ep: Episode, picked_up: bool = False) -> bytes:
        meta = EpisodeMeta(request_id=ep.request_id, claim_id=ep.claim_id, user=self.user, robot=self.robot,
                           mode=ep.mode, policy_version=ep.policy_version, task=ep.task,
                           stop_reason=ep.stop_reason, start_goal_m=ep.start_goal_m, picked_up=picked_up,
                           steps=self.steps, started_ns=ep.started_ns, ended_ns=max(ep.ended_ns, ep.started_ns))
        return self.w.finish(meta)
