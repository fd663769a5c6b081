"""The policy's observation: the last HISTORY frames, oldest first, flattened.

One frame is [goal distance (m, clipped to MAX_GOAL_DISTANCE), goal angle (rad, + = left),
features...] where the features are

  boundary   the floor-boundary points: row / image height of `boundary_columns` evenly spaced
             image columns (1 = no floor visible); ground truth in the simulator, the perception
             backbone's output on a robot (ours)
  rays       11 depth rays parallel to the floor, distance / depth range (DepthRays baseline)

The goal distance and angle are `toward` the goal itself, or toward the next of the waypoints that
the robot's own map of the floor boundary gives (contracts.policy.waypoints): a policy trained on
either drives as it was trained (`ObsSpec.guided`), which the ONNX model's metadata says
(`metadata` / `from_metadata`).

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
Toward = Literal["goal", "waypoints"]


@dataclass(frozen=True)
class ObsSpec:
    kind: Kind = "boundary"
    features: int = 32  # boundary columns (SimConfig.boundary_columns) or depth rays
    history: int = HISTORY
    toward: Toward = "goal"

    def __post_init__(self) -> None:
        if self.kind not in ("boundary", "rays"):
            raise ValueError(f"obs kind {self.kind!r}: give boundary or rays")
        if self.toward not in ("goal", "waypoints"):
            raise ValueError(f"goal features toward {self.toward!r}: give goal or waypoints")
        self.guided(self.toward == "waypoints")

    def guided(self, waypoints: bool | None = None) -> bool:
        """Whether its goal features point at the robot's own waypoints: as it was trained unless
        `waypoints` says otherwise. The waypoints map the floor boundary: a policy that does not see
        it cannot drive toward them."""
        on = self.toward == "waypoints" if waypoints is None else waypoints
        if on and self.kind != "boundary":
            raise ValueError(f"waypoints map the floor boundary, which a {self.kind} policy does not see; "
                             "drive it without waypoints")
        return on

    def guided_where_it_can(self, waypoints: bool | None = None) -> bool:
        """`guided`, for one switch given to many policies at once (`fleet eval --policy all`, a robot's
        folder of versions): a policy that does not see the floor boundary drives straight at the goal."""
        return self.kind == "boundary" and self.guided(waypoints)

    def metadata(self) -> dict[str, str]:
        """What an exported model's metadata says of the observation it takes."""
        return {"obs_kind": self.kind, "obs_features": str(self.features), "history": str(self.history),
                "angle_index": str(self.angle_index), "obs_dim": str(self.dim), "obs_toward": self.toward}

    @classmethod
    def from_metadata(cls, meta: dict[str, str]) -> ObsSpec:
        """The spec of an exported model's metadata (`metadata`; models from before `obs_toward` drive
        toward the goal)."""
        missing = [k for k in ("obs_kind", "obs_features", "history") if k not in meta]
        if missing:
            raise ValueError(f"its metadata has no {', '.join(missing)}: not a policy services.learner.export wrote")
        return cls(meta["obs_kind"], int(meta["obs_features"]), int(meta["history"]),  # type: ignore[arg-type]
                   meta.get("obs_toward", "goal"))  # type: ignore[arg-type]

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
