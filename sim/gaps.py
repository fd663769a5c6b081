"""The gaps between simulation and a real OpenBot, as knobs (all off by default).

Actuation: per-wheel gain mismatch (sampled per episode), a dead band under which a motor does
not turn (static friction, PWM threshold), and a delay (Bluetooth/serial/firmware latency).
Pose: the phone's visual tracking (ARCore) reports the pose with white noise and a drift that
grows with the distance driven, and loses tracking now and then (the pose freezes until it
relocalises). Sensors: noise on sonar, IMU, encoders, depth rays and the floor boundary.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Gaps:
    wheel_gain: tuple[float, float] = (1.0, 1.0)  # left, right: multiplied into commands
    wheel_gain_spread: float = 0.0  # each episode, gains *= U(1 - s, 1 + s) per wheel
    dead_band: float = 0.0  # |command| below this gives 0
    delay_s: float = 0.0  # actuation delay, resolved to physics substeps
    delay_spread_s: float = 0.0  # each episode, delay += U(-s, s) (at least 0)
    pose_noise: tuple[float, float] = (0.0, 0.0)  # white noise std (m, rad) per reading
    pose_drift: tuple[float, float] = (0.0, 0.0)  # random-walk std per sqrt(m driven) (m, rad)
    tracking_loss_rate: float = 0.0  # expected losses per second of driving
    tracking_loss_s: tuple[float, float] = (0.5, 2.0)  # duration of one loss
    end_on_tracking_loss: bool = False  # the app stops an episode when tracking is lost
    sonar_noise: float = 0.0  # m
    gyro_noise: float = 0.0  # rad/s
    accel_noise: float = 0.0  # m/s^2
    encoder_noise: float = 0.0  # ticks
    depth_ray_noise: float = 0.0  # in normalised units
    boundary_noise: float = 0.0  # pixels

    def __post_init__(self) -> None:
        if not 0 <= self.dead_band < 1:
            raise ValueError(f"dead_band {self.dead_band} must be in [0, 1)")
        if min(self.delay_s, self.delay_spread_s, self.tracking_loss_rate, self.wheel_gain_spread) < 0:
            raise ValueError(f"delay, tracking loss rate and gain spread must be >= 0: {self}")

    @property
    def active(self) -> bool:
        return self != Gaps()


class GapState:
    """The per-episode state of the gaps: sampled gains, pending commands, drift, loss timer."""

    def __init__(self, gaps: Gaps, rng: np.random.Generator, timestep: float, substeps: int) -> None:
        self.g = gaps
        self.rng = rng
        self.substeps = substeps
        self.dt = timestep * substeps
        s = gaps.wheel_gain_spread
        self.gain = np.asarray(gaps.wheel_gain) * (rng.uniform(1 - s, 1 + s, 2) if s else 1.0)
        d = gaps.delay_spread_s
        delay = round(max(0.0, gaps.delay_s + (rng.uniform(-d, d) if d else 0.0)) / timestep)
        # A delay of q control steps and r substeps: the first r substeps of each control step
        # still run the command of q + 1 steps ago, the rest the one of q steps ago.
        self.delay_steps, self.delay_sub = divmod(delay, substeps)
        self.pending: deque[np.ndarray] = deque(
            [np.zeros(2)] * (self.delay_steps + 1), maxlen=self.delay_steps + 2
        )
        self.drift = np.zeros(3)
        self.lost_for = 0.0
        self.last_estimate: tuple[float, float, float] | None = None

    def actuate(self, command: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """(substeps, motor command) segments to run for this control step."""
        u = np.where(np.abs(command) < self.g.dead_band, 0.0, command) * self.gain
        u = np.clip(u, -1.0, 1.0)
        self.pending.append(u)
        now = self.pending[-1 - self.delay_steps]
        if self.delay_sub == 0:
            return [(self.substeps, now)]
        before = self.pending[-2 - self.delay_steps]
        return [(self.delay_sub, before), (self.substeps - self.delay_sub, now)]

    def estimate(
        self, pose: tuple[float, float, float], moved: float
    ) -> tuple[tuple[float, float, float], bool]:
        """The tracked pose after the robot moved `moved` metres, and whether tracking holds."""
        g, rng = self.g, self.rng
        if self.lost_for > 0:
            self.lost_for -= self.dt
            if self.lost_for > 0 and self.last_estimate is not None:
                return self.last_estimate, False
        elif g.tracking_loss_rate and rng.random() < 1 - math.exp(-g.tracking_loss_rate * self.dt):
            self.lost_for = float(rng.uniform(*g.tracking_loss_s))
            if self.last_estimate is not None:
                return self.last_estimate, False
        if any(g.pose_drift) and moved > 0:
            sx, syaw = g.pose_drift
            self.drift += rng.normal(0.0, 1.0, 3) * np.array([sx, sx, syaw]) * math.sqrt(moved)
        nx, nyaw = g.pose_noise
        noise = rng.normal(0.0, 1.0, 3) * np.array([nx, nx, nyaw]) if (nx or nyaw) else 0.0
        est = np.asarray(pose) + self.drift + noise
        self.last_estimate = (float(est[0]), float(est[1]), float(math.remainder(est[2], math.tau)))
        return self.last_estimate, True

    def noisy(
        self, values: np.ndarray, std: float, lo: float | None = None, hi: float | None = None
    ) -> np.ndarray:
        if not std:
            return values
        out = values + self.rng.normal(0.0, std, np.shape(values))
        return np.clip(out, lo, hi) if lo is not None or hi is not None else out
