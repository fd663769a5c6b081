"""The paper's unicycle model (eq. 1) and the task-space control interface built on it.

    v_l = (cos a - sin a) / sqrt 2,   v_r = (cos a + sin a) / sqrt 2

with a the goal (or target) heading in the robot frame, positive to the left. Straight ahead
gives equal forward commands, a target to the left turns left on the spot, one behind drives
backward. The learner's residual policy adds its (dv_l, dv_r) to these.
"""

from __future__ import annotations

import math

import numpy as np

_SQRT2 = math.sqrt(2.0)


def wheels(alpha: float) -> tuple[float, float]:
    """Left and right wheel commands in [-1, 1] toward heading `alpha` (rad, robot frame)."""
    c, s = math.cos(alpha), math.sin(alpha)
    return (c - s) / _SQRT2, (c + s) / _SQRT2


def heading_to(pose: tuple[float, float, float], target: tuple[float, float]) -> tuple[float, float]:
    """Distance (m) and heading (rad, in (-pi, pi], positive left) of a target from a pose."""
    x, y, yaw = pose
    dx, dy = target[0] - x, target[1] - y
    a = math.atan2(dy, dx) - yaw
    return math.hypot(dx, dy), math.atan2(math.sin(a), math.cos(a))


def task_to_wheels(x: float, y: float, theta: float, turn_gain: float = 1.0) -> tuple[float, float]:
    """Task-space command to wheel commands.

    (x, y) in [-1, 1]^2 is the relative position target in the robot frame (scaled: 1 = as far
    as the robot drives at full speed in one control step and beyond), theta in [-1, 1] the
    relative heading target as a fraction of pi. Toward a position target the unicycle model
    applies, scaled by how far the target is (so (0, 0) stops); with no position target the
    robot turns on the spot toward theta.
    """
    r = min(math.hypot(x, y), 1.0)
    if r > 1e-3:
        vl, vr = wheels(math.atan2(y, x))
        return vl * r, vr * r
    w = float(np.clip(turn_gain * theta, -1.0, 1.0))
    return -w, w
