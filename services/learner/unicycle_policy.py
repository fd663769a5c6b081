"""The unicycle controller of the paper (eq. 1), vectorised, and as a baseline policy on its own.

    v_l = (cos a - sin a) / sqrt 2,   v_r = (cos a + sin a) / sqrt 2

a the goal heading in the robot frame (+ = left). The scalar form is sim.unicycle.wheels; this is
the same formula over arrays, for batches of envs and for the residual policy's base command.
"""

from __future__ import annotations

import numpy as np

from services.learner.observations import ObsSpec


def wheels(alpha: np.ndarray) -> np.ndarray:
    """[..., 2] left and right wheel commands in [-1, 1] toward headings alpha [...]."""
    c, s = np.cos(alpha), np.sin(alpha)
    return (np.stack((c - s, c + s), axis=-1) / np.sqrt(2.0)).astype(np.float32)


def command(alpha: np.ndarray, residual: np.ndarray, reverse_limit: float = 1.0) -> np.ndarray:
    """The residual policy's wheel commands [..., 2]: clip(eq. 1 + residual, -1, 1), with the forward
    speed (left + right) / 2 floored at -reverse_limit and the turn (right - left) / 2 kept (the
    camera looks ahead; 1 leaves the command as is). Floored, |forward| + |turn| only shrinks, so
    the command stays in [-1, 1]."""
    w = np.clip(wheels(alpha) + residual, -1.0, 1.0)
    if reverse_limit >= 1.0:
        return w
    forward = np.maximum(w.mean(axis=-1), -reverse_limit)
    turn = (w[..., 1] - w[..., 0]) / 2
    return np.stack((forward - turn, forward + turn), axis=-1).astype(np.float32)


class UnicyclePolicy:
    """The baseline: drive toward the goal with the unicycle commands alone, blind to obstacles."""

    name = "unicycle"

    def __init__(self, spec: ObsSpec | None = None) -> None:
        self.spec = spec or ObsSpec()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return wheels(obs[:, self.spec.angle_index])
