"""Rewards, computed by the learner from an episode's log, never by the robot (so the reward can
change without a new app): the paper's terminal rewards plus a shaping term.

  goal reached                        +5
  collision                           -1
  tracking lost during automatic drive -0.5   (in teleop the policy did not drive: no penalty)
  shaping, every step                 PROGRESS * (goal distance before - after)  [m]
                                      - TIME_PENALTY

The progress term is dense and sums over an episode to (start distance - final distance), so it
cannot be farmed by driving back and forth; the time penalty makes the shortest drive the best.
"""

from __future__ import annotations

import numpy as np

GOAL_REWARD, COLLISION_REWARD, TRACKING_LOST_REWARD = 5.0, -1.0, -0.5
PROGRESS = 1.0  # per metre toward the goal
TIME_PENALTY = 0.01  # per step (10 Hz): 4 over a 400-step timeout
#: Stop reasons that end the task (no value after them); timeout and operator_release only cut
#: the episode short, so their last step is not a terminal state.
TERMINAL = ("goal_reached", "collision", "tracking_lost")


def terminal_reward(stop_reason: str, mode: str = "policy") -> float:
    if stop_reason == "goal_reached":
        return GOAL_REWARD
    if stop_reason == "collision":
        return COLLISION_REWARD
    if stop_reason == "tracking_lost" and mode == "policy":
        return TRACKING_LOST_REWARD
    return 0.0


def rewards(goal_distance: np.ndarray, stop_reason: str, mode: str = "policy") -> np.ndarray:
    """Reward of each of the T steps, from the goal distance before each step and after the last
    ([T + 1], m) and the stop reason (bus.recording.STOP_REASONS)."""
    d = np.asarray(goal_distance, np.float64)
    r = PROGRESS * (d[:-1] - d[1:]) - TIME_PENALTY
    if len(r):
        r[-1] += terminal_reward(stop_reason, mode)
    return r.astype(np.float32)
