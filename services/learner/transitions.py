"""Episode logs -> transitions (obs, action, reward, next_obs, done), one code path for both
sources: a recording uploaded by a robot (`from_recording`) and an episode just driven in the
simulator (`from_sim`) both become an `EpisodeLog`, and only `transitions` turns a log into
training data.

The action in a log is what the policy commanded, the wheel commands (the ONNX model's output);
the residual the actor is trained on is recovered as wheels - unicycle(goal angle of the newest
frame). Where the command was clipped to [-1, 1] this gives the residual that was in effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet.recording import inspect, messages
from services.learner import rewards as R
from services.learner import unicycle_policy
from services.learner.observations import ObsSpec

#: ProceduralSimEnv's info["reason"] in the recording's vocabulary (fleet.recording.STOP_REASONS)
SIM_REASONS = {"goal": "goal_reached", "collision": "collision", "tracking_lost": "tracking_lost", "timeout": "timeout"}


@dataclass
class EpisodeLog:
    observations: np.ndarray  # [T, obs_dim] float32, the policy's input at each step
    wheels: np.ndarray  # [T, 2] the commanded (left, right)
    goal_distance: np.ndarray  # [T + 1] m, before each step and after the last
    stop_reason: str  # fleet.recording.STOP_REASONS
    mode: str = "policy"  # policy | teleop
    # The observation after the last step: the simulator has it, a recording does not (its last
    # step is then usable only when it ends the task).
    final_observation: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.wheels)


@dataclass
class Transitions:
    obs: np.ndarray  # [N, obs_dim]
    action: np.ndarray  # [N, 2] residual
    reward: np.ndarray  # [N]
    next_obs: np.ndarray  # [N, obs_dim]
    done: np.ndarray  # [N] 1.0 where the next state is terminal

    def __len__(self) -> int:
        return len(self.reward)


def from_sim(
    observations: list[np.ndarray] | np.ndarray,
    wheels: list[np.ndarray] | np.ndarray,
    goal_distance: list[float] | np.ndarray,
    reason: str,
    final_observation: np.ndarray,
) -> EpisodeLog:
    """A simulated episode (reason: ProceduralSimEnv's info["reason"]) as a log."""
    return EpisodeLog(
        np.asarray(observations, np.float32),
        np.asarray(wheels, np.float32),
        np.asarray(goal_distance, np.float64),
        SIM_REASONS[reason],
        "policy",
        np.asarray(final_observation, np.float32),
    )


def _position(msg: dict) -> tuple[float, float]:
    p = msg["pose"]["position"]
    return float(p["x"]), float(p["y"])


def from_recording(data: bytes) -> EpisodeLog | None:
    """A recording's log (fleet/recording.py): its /policy steps (observation, action) with the
    /pose of each step relative to the /goal, and the stop reason. None when it has no policy
    steps (teleop): there is no policy observation to learn from. The last step's after-distance
    is the last pose's (a recording has no pose after its last step)."""
    meta = inspect(data).meta
    goal: tuple[float, float] | None = None
    poses: list[tuple[float, float]] = []
    obs: list[list[float]] = []
    act: list[list[float]] = []
    for topic, _, msg in messages(data, ["/goal", "/pose", "/policy"]):
        if topic == "/goal":
            goal = _position(msg)
        elif topic == "/pose":
            poses.append(_position(msg))
        else:
            obs.append(msg["observation"])
            act.append(msg["action"])
    if not obs or goal is None or not poses:
        return None
    n = min(len(obs), len(poses))
    dist = [math.dist(p, goal) for p in poses[:n]]
    return EpisodeLog(
        np.asarray(obs[:n], np.float32),
        np.asarray(act[:n], np.float32),
        np.asarray([*dist, dist[-1]]),
        meta.stop_reason,
        meta.mode,
    )


def of_recording(data: bytes, spec: ObsSpec, residual_scale: float = 1.0,
                 wheel_scale: tuple[float, float] = (1.0, 1.0)) -> Transitions | None:
    """An uploaded recording's transitions for a policy of `spec`; None when it has none to give
    (teleop, or another policy's observations). What the online and the offline learner both use.
    `wheel_scale`: that of the version that drove it (services.learner.calibration): the actor's
    command is the logged one before the scale."""
    log = from_recording(data)
    if log is None or log.observations.shape[1:] != (spec.dim,):
        return None
    log.wheels = log.wheels / np.asarray(wheel_scale, np.float32)
    return transitions(log, spec, residual_scale)


def transitions(log: EpisodeLog, spec: ObsSpec, residual_scale: float = 1.0) -> Transitions:
    """The log's steps as SAC transitions (rewards: services.learner.rewards)."""
    n = len(log)
    obs = log.observations
    if obs.shape[1:] != (spec.dim,):
        raise ValueError(f"observations of shape {obs.shape[1:]} do not match the policy's ({spec.dim},)")
    base = unicycle_policy.wheels(obs[:, spec.angle_index])
    residual = np.clip(log.wheels - base, -residual_scale, residual_scale)
    reward = R.rewards(log.goal_distance, log.stop_reason, log.mode)
    terminal = log.stop_reason in R.TERMINAL
    done = np.zeros(n, np.float32)
    done[-1] = float(terminal)
    last = log.final_observation if log.final_observation is not None else obs[-1]
    next_obs = np.concatenate((obs[1:], last[None]), axis=0)
    keep = n if terminal or log.final_observation is not None else n - 1
    return Transitions(obs[:keep], residual[:keep], reward[:keep], next_obs[:keep], done[:keep])
