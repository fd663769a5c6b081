"""A seeded synthetic drive: the true path of an OpenBot and what its sensors would report.

The wheels have scale errors (the left wheel 2 % larger, as with a worn tyre) and tick quantisation,
the gyro a small bias and noise, the visual tracker cm-level noise, a dropout and outlier jumps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from contracts.policy.geometry import OPENBOT


@dataclass
class Drive:
    t: np.ndarray  # s, step times
    truth: np.ndarray  # (n, 3) x, y, theta
    wheel_speeds: np.ndarray  # (n, 2) m/s from tick deltas over each step
    gyro: np.ndarray  # (n,) rad/s
    visual: list[tuple[float, float, float] | None]  # None while tracking is lost
    outliers: list[int] = field(default_factory=list)  # steps whose visual pose is a jump
    dt: float = 0.1


def drive(seed: int = 0, seconds: float = 60.0, dt: float = 0.1, loss: tuple[float, float] = (25.0, 35.0),
          outlier_times: tuple[float, ...] = (8.0, 15.5, 45.0, 52.3), jump_m: float = 0.8,
          left_scale: float = 1.02, right_scale: float = 1.0, gyro_bias: float = 0.002) -> Drive:
    rng = np.random.default_rng(seed)
    n = round(seconds / dt)
    t = np.arange(n) * dt
    v = 0.30 + 0.05 * np.sin(2 * math.pi * t / 20)
    w = 0.35 * np.sin(2 * math.pi * t / 17) + 0.1 * np.sin(2 * math.pi * t / 5.3)
    half = OPENBOT.track_m / 2
    mpt = OPENBOT.metres_per_tick
    truth = np.zeros((n, 3))
    dist = np.zeros(2)  # metres each wheel's encoder believes it rolled
    ticks_before = np.zeros(2)
    speeds = np.zeros((n, 2))
    gyro = np.zeros(n)
    for i in range(1, n):
        x, y, th = truth[i - 1]
        truth[i] = (x + v[i - 1] * math.cos(th) * dt, y + v[i - 1] * math.sin(th) * dt, th + w[i - 1] * dt)
        wheel = np.array([v[i - 1] - w[i - 1] * half, v[i - 1] + w[i - 1] * half])
        dist += wheel * dt * np.array([left_scale, right_scale]) * (1 + 0.01 * rng.standard_normal(2))
        ticks = np.floor(dist / mpt)
        speeds[i] = (ticks - ticks_before) * mpt / dt
        ticks_before = ticks
        gyro[i] = w[i - 1] + gyro_bias + 0.02 * rng.standard_normal()
    visual: list[tuple[float, float, float] | None] = []
    outliers = []
    for i in range(n):
        if loss[0] <= t[i] < loss[1]:
            visual.append(None)
            continue
        x, y, th = truth[i]
        pose = (x + 0.02 * rng.standard_normal(), y + 0.02 * rng.standard_normal(),
                th + 0.01 * rng.standard_normal())
        if any(abs(t[i] - to) < dt / 2 for to in outlier_times):
            a = rng.uniform(0, 2 * math.pi)
            pose = (pose[0] + jump_m * math.cos(a), pose[1] + jump_m * math.sin(a), pose[2] + 0.5)
            outliers.append(i)
        visual.append(pose)
    return Drive(t, truth, speeds, gyro, visual, outliers, dt)


def dead_reckon(start: tuple[float, float, float], speeds: np.ndarray, dt: float) -> np.ndarray:
    """Wheel odometry alone from `start`: the baseline the EKF must beat."""
    out = np.zeros((len(speeds), 3))
    x, y, th = start
    for i, (vl, vr) in enumerate(speeds):
        v, w = OPENBOT.wheels_to_twist(vl, vr)
        x, y, th = x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th + w * dt
        out[i] = (x, y, th)
    return out
