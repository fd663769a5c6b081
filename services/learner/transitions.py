"""Episode logs -> transitions (obs, action, reward, next_obs, discount), one code path for both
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

from bus.recording import inspect, messages
from contracts.policy import unicycle as unicycle_policy
from contracts.policy.observations import ObsSpec
from services.learner import rewards as R

#: ProceduralSimEnv's info["reason"] in the recording's vocabulary (bus.recording.STOP_REASONS)
SIM_REASONS = {"goal": "goal_reached", "collision": "collision", "tracking_lost": "tracking_lost", "timeout": "timeout"}


@dataclass
class EpisodeLog:
    observations: np.ndarray  # [T, obs_dim] float32, the policy's input at each step
    wheels: np.ndarray  # [T, 2] the commanded (left, right)
    goal_distance: np.ndarray  # [T + 1] m, before each step and after the last
    stop_reason: str  # bus.recording.STOP_REASONS
    mode: str = "policy"  # policy | teleop
    # The observation after the last step: the simulator has it, a recording does not (its last
    # step is then usable only when it ends the task).
    final_observation: np.ndarray | None = None
    # What the goal features pointed at (ObsSpec.toward) as the robot recorded it; None: not recorded
    # (recordings from before 2026-12-18).
    toward: str | None = None

    def __len__(self) -> int:
        return len(self.wheels)


@dataclass
class Transitions:
    obs: np.ndarray  # [N, obs_dim]
    action: np.ndarray  # [N, 2] residual
    reward: np.ndarray  # [N]
    next_obs: np.ndarray  # [N, obs_dim]
    # [N] the factor on next_obs's value in the TD target: gamma^m for a transition of m steps
    # (n-step returns), 0 where it ends the task
    discount: np.ndarray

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
    """A recording's log (bus/recording.py): its /policy steps (observation, action) with the
    /pose of each step relative to the /goal, and the stop reason. None when it has no policy
    steps (teleop): there is no policy observation to learn from. The last step's after-distance
    is the last pose's (a recording has no pose after its last step)."""
    meta = inspect(data).meta
    goal: tuple[float, float] | None = None
    poses: list[tuple[float, float]] = []
    obs: list[list[float]] = []
    act: list[list[float]] = []
    toward: set[str | None] = set()
    for topic, _, msg in messages(data, ["/goal", "/pose", "/policy"]):
        if topic == "/goal":
            goal = _position(msg)
        elif topic == "/pose":
            poses.append(_position(msg))
        else:
            obs.append(msg["observation"])
            act.append(msg["action"])
            toward.add(msg.get("toward"))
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
        toward=toward.pop() if len(toward) == 1 else "mixed",  # one driver per episode: never
    )


def of_recording(data: bytes, spec: ObsSpec, returns: Returns | None = None,
                 wheel_scale: tuple[float, float] = (1.0, 1.0)) -> Transitions | None:
    """An uploaded recording's transitions for a policy of `spec`; None when it has none to give
    (teleop, or another policy's observations: another size, or goal features that pointed elsewhere
    than `spec.toward`, as the robot recorded). What the online and the offline learner both use.
    `wheel_scale`: that of the version that drove it (services.learner.calibration): the actor's
    command is the logged one before the scale."""
    log = from_recording(data)
    if log is None or unusable(log, spec):
        return None
    log.wheels = log.wheels / np.asarray(wheel_scale, np.float32)
    return transitions(log, spec, returns)


def unusable(log: EpisodeLog, spec: ObsSpec) -> str:
    """Why a recording's policy steps are another policy's observations than one of `spec`'s ("" when
    they are its own)."""
    if log.observations.shape[1:] != (spec.dim,):
        return f"its observations have {log.observations.shape[1]} numbers, the policy's {spec.dim}"
    if log.toward not in (None, spec.toward):
        return f"its goal features pointed at the {log.toward}, the policy's at the {spec.toward}"
    return ""


@dataclass(frozen=True)
class Returns:
    """How a log's rewards become a transition's: the SAC config's residual scale, discount and
    n-step horizon (SACConfig.returns())."""

    residual_scale: float = 1.0
    gamma: float = 0.99
    n_step: int = 1


def transitions(log: EpisodeLog, spec: ObsSpec, returns: Returns | None = None) -> Transitions:
    """The log's steps as SAC transitions (rewards: services.learner.rewards). With n-step returns
    a transition from step t sums the discounted rewards of steps t..t+m-1 and bootstraps from the
    observation after them, m = n_step or fewer where the episode ends first (the entropy of the
    steps between is left out, as is usual for n-step SAC)."""
    r = returns or Returns()
    n = len(log)
    obs = log.observations
    if obs.shape[1:] != (spec.dim,):
        raise ValueError(f"observations of shape {obs.shape[1:]} do not match the policy's ({spec.dim},)")
    if r.n_step < 1:
        raise ValueError(f"n_step must be at least 1, got {r.n_step}")
    base = unicycle_policy.wheels(obs[:, spec.angle_index])
    residual = np.clip(log.wheels - base, -r.residual_scale, r.residual_scale)
    reward = R.rewards(log.goal_distance, log.stop_reason, log.mode).astype(np.float64)
    terminal = log.stop_reason in R.TERMINAL
    has_final = log.final_observation is not None
    # a recording has no observation after its last step: that step is usable only when it ends the task
    keep = n if terminal or has_final else n - 1
    # after[t]: the observation after step t (after a last step that ends the task, any will do)
    after = np.concatenate((obs[1:], (log.final_observation if has_final else obs[-1])[None]))
    # the last step a transition may sum: the episode's, or (no observation after it) the one before
    last = n - 1 if terminal or has_final else n - 2
    start = np.arange(keep)
    end = np.minimum(start + r.n_step - 1, last)  # the last step each transition sums
    steps = end - start + 1
    powers = r.gamma ** np.arange(r.n_step)
    window = np.arange(r.n_step)[None, :] < steps[:, None]
    idx = np.minimum(start[:, None] + np.arange(r.n_step)[None, :], n - 1)
    summed = (reward[idx] * powers * window).sum(1)
    ends = terminal & (end == n - 1)
    discount = np.where(ends, 0.0, r.gamma ** steps)
    return Transitions(obs[:keep], residual[:keep], summed.astype(np.float32), after[end].astype(np.float32),
                       discount.astype(np.float32))
