"""The unicycle controller of the paper (eq. 1), vectorised, and as a baseline policy on its own.

    v_l = (cos a - sin a) / sqrt 2,   v_r = (cos a + sin a) / sqrt 2

a the goal heading in the robot frame (+ = left). The scalar form is sim.unicycle.wheels; this is
the same formula over arrays, for batches of envs and for the residual policy's base command.
"""

from __future__ import annotations

import numpy as np

from contracts.policy.observations import ObsSpec


def wheels(alpha: np.ndarray) -> np.ndarray:
    """[..., 2] left and right wheel commands in [-1, 1] toward headings alpha [...]."""
    c, s = np.cos(alpha), np.sin(alpha)
    return (np.stack((c - s, c + s), axis=-1) / np.sqrt(2.0)).astype(np.float32)


def command(alpha: np.ndarray, residual: np.ndarray, reverse_to_turn: bool = False) -> np.ndarray:
    """The residual policy's wheel command: clip(eq. 1 + residual, -1, 1). With `reverse_to_turn`,
    a negative forward speed f = (l + r) / 2 is cut to 0 and |f| is added to the turn
    t = (r - l) / 2 toward the goal (sign of alpha): the robot turns on the spot where it would reverse.
    export.DeployedPolicy computes the same in the ONNX graph."""
    w = np.clip(wheels(alpha) + residual, -1.0, 1.0)
    if not reverse_to_turn:
        return w
    f, t = w.mean(axis=-1), (w[..., 1] - w[..., 0]) / 2
    t = t + np.sign(alpha) * np.maximum(-f, 0.0)
    f = np.maximum(f, 0.0)
    return np.clip(np.stack((f - t, f + t), axis=-1), -1.0, 1.0).astype(np.float32)


class UnicyclePolicy:
    """The baseline: drive toward the goal with the unicycle commands alone, blind to obstacles."""

    name = "unicycle"

    def __init__(self, spec: ObsSpec | None = None) -> None:
        self.spec = spec or ObsSpec()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return wheels(obs[:, self.spec.angle_index])
