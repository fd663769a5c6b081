"""The policy's observation: the last HISTORY frames, oldest first, flattened.

One frame is [goal distance (m, clipped to MAX_GOAL_DISTANCE), goal angle (rad, + = left),
features...] where the features are

  boundary   the floor-boundary points: row / image height of `boundary_columns` evenly spaced
             image columns (1 = no floor visible); ground truth in the simulator, the perception
             backbone's output on a robot (ours)
  rays       11 depth rays parallel to the floor, distance / depth range (DepthRays baseline)

At the start of an episode the history is the first frame repeated. The newest frame is last, so
its goal angle, the unicycle's input, sits at index (HISTORY - 1) * frame_dim + 1.
The same code builds it in the simulator (vectorised over envs) and on a robot (one env).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

HISTORY = 5  # as the paper
MAX_GOAL_DISTANCE = 5.0  # m; beyond it the goal is just "far"
Kind = Literal["boundary", "rays"]


@dataclass(frozen=True)
class ObsSpec:
    kind: Kind = "boundary"
    features: int = 32  # boundary columns (SimConfig.boundary_columns) or depth rays
    history: int = HISTORY

    @property
    def frame_dim(self) -> int:
        return 2 + self.features

    @property
    def dim(self) -> int:
        return self.history * self.frame_dim

    @property
    def angle_index(self) -> int:
        """Index of the newest frame's goal angle in the flat observation."""
        return (self.history - 1) * self.frame_dim + 1

    def sim_observations(self) -> tuple[str, ...]:
        """The ProceduralSimEnv observations a frame is made of."""
        return ("goal", self.kind)

    def frame(self, goal: np.ndarray, features: np.ndarray) -> np.ndarray:
        """Frames [..., frame_dim] from goal [..., 2] (distance, angle) and features [..., features]."""
        f = np.concatenate((goal, features), axis=-1).astype(np.float32)
        np.minimum(f[..., 0], MAX_GOAL_DISTANCE, out=f[..., 0])
        return f

    def sim_frame(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Frames from a ProceduralSimEnv (or VecProceduralSim) observation dict."""
        return self.frame(obs["goal"], obs[self.kind])


class History:
    """The stacked observations of `n` episodes running side by side."""

    def __init__(self, spec: ObsSpec, n: int = 1) -> None:
        self.spec = spec
        self._frames = np.zeros((n, spec.history, spec.frame_dim), np.float32)

    def reset(self, frames: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:
        """Start episodes (all, or those where `which` is True) at `frames` [n, frame_dim]."""
        if which is None:
            self._frames[:] = frames[:, None, :]
        else:
            self._frames[which] = frames[which][:, None, :]
        return self.observation()

    def push(self, frames: np.ndarray) -> np.ndarray:
        """Append one frame per episode; the oldest drops out."""
        self._frames[:, :-1] = self._frames[:, 1:]
        self._frames[:, -1] = frames
        return self.observation()

    def observation(self) -> np.ndarray:
        """[n, dim] float32, a fresh array."""
        return self._frames.reshape(len(self._frames), -1).copy()
