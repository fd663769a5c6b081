"""The app's Body, PoseSource and Camera over one ProceduralSimEnv (robots/app/interfaces.py).

`drive` is the sim's control step (10 Hz of physics), `read` the telemetry after it, so `RobotApp.tick`
sees the robot as the real one's serial reports show it. The pose source is the env's tracked pose (noise,
drift and tracking-loss periods of sim.gaps), fused with the wheels and gyro by the app's own EKF.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from robots.app.interfaces import BodyReading, PoseSample
from sim.env import ProceduralSimEnv
from sim.render import Frames
from sim.robot.openbot import BODY
from sim.sensors import Telemetry

BATTERY_FULL_V = 12.4
BATTERY_SWAP_V = 10.0  # below this at an episode's start the worker puts in a charged battery
DISCHARGE_V_PER_S = 0.002  # while driving: a full battery lasts ~20 min of driving, as a 3S pack in an OpenBot


class SimBody:
    def __init__(self, env: ProceduralSimEnv):
        self.env = env
        self.volts = BATTERY_FULL_V
        self.obs: dict[str, np.ndarray] = {}
        self._dt = 1.0 / env.config.control_hz
        self._ticks_per_rev = env.config.ticks_per_rev
        self.telemetry: Telemetry | None = None

    def reset(self, obs: dict[str, np.ndarray]) -> None:
        """A new episode started in the env (reset by the caller)."""
        self.obs = obs
        self.telemetry = self.env.telemetry()
        if self.volts < BATTERY_SWAP_V:
            self.volts = BATTERY_FULL_V

    def read(self) -> BodyReading:
        t = self.telemetry or self.env.telemetry()
        rad_s = t.wheel_speed
        radius = BODY.wheel_radius  # the sim's wheels roll on openbot.xml's
        bump = "cf" if t.bump_front else ("bb" if t.bump_back else None)
        return BodyReading(
            connected=True, wheel_speeds=(rad_s[0] * radius, rad_s[1] * radius),
            rpm=(rad_s[0] * 60 / math.tau, rad_s[1] * 60 / math.tau), ticks=t.wheel_ticks,
            sonar_cm=round(t.sonar * 100, 1), bump=bump, volts=round(self.volts, 3), gyro=t.gyro,
            accel=t.accelerometer)

    def drive(self, left: float, right: float) -> None:
        self.obs = self.env.step(np.array((left, right)))[0]
        self.telemetry = self.env.telemetry()
        if left or right:
            self.volts -= DISCHARGE_V_PER_S * self._dt

    def boundary(self) -> np.ndarray:
        """The (noisy) floor boundary of this step: the policy's features, as in the learner's training."""
        return self.obs["boundary"]


class SimPose:
    """The phone's visual tracking as the sim models it; frozen (tracking False) during a loss."""

    def __init__(self, body: SimBody):
        self.body = body

    def latest(self) -> PoseSample | None:
        t = self.body.telemetry
        if t is None:
            return None
        x, y, yaw = t.pose_estimate
        return PoseSample(int(t.time * 1e9), x, y, yaw, tracking=t.tracking)

    def close(self) -> None:
        pass


class SimCamera:
    """JPEGs of the robot's camera, at most `max_fps`, and with `depth` the metric depth image rendered with
    each of them (the phone's depth API, which the labeler labels from). The env must be made with
    render_mode="rgb_array". Rendering is off unless asked: the colour image costs ~1.5-2 ms a frame, the depth
    (the renderer's second, flat-coloured pass, which also gives the simulator's floor mask) about as much again.

    After a grab, `last` holds what was rendered (`sim.render.Frames`: rgb, and with depth the depth in metres
    and the ground-truth floor; depth and floor are None without depth) and `last_ns` its time."""

    def __init__(self, env: ProceduralSimEnv, max_fps: float = 10.0, quality: int = 80, depth: bool = False):
        self.env = env
        self.period_ns = int(1e9 / max_fps)
        self.quality = quality
        self.depth = depth
        self._last_ns: int | None = None
        self.last: Frames | None = None
        self.last_ns: int | None = None

    def grab(self, now_ns: int) -> bytes | None:
        if self._last_ns is not None and now_ns - self._last_ns < self.period_ns:
            return None
        self._last_ns = now_ns
        self.last = self.last_ns = None
        if self.depth:
            if self.env.render_mode != "rgb_array" or self.env.world is None:
                return None
            frames = self.env.frames()  # one renderer: the colour pass and the depth (+ floor) pass
        else:
            rgb = self.env.render()
            if rgb is None:
                return None
            frames = Frames(rgb, None, None)  # type: ignore[arg-type]
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(frames.rgb, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            return None
        self.last, self.last_ns = frames, now_ns
        return jpeg.tobytes()

    def depth_at(self, t_ns: int) -> np.ndarray | None:
        """The depth (h, w, metres) rendered with the frame grabbed at `t_ns`, or None (no depth, no frame then)."""
        if self.last is None or self.last_ns != t_ns:
            return None
        return self.last.depth

    def close(self) -> None:
        self.env.close()
