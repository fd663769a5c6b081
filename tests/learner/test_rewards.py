"""Rewards from logs: the same code for a simulated episode and an uploaded recording."""

import math

import numpy as np
import pytest

from bus.recording import EpisodeMeta, RecordingWriter, pose_msg, stamp
from contracts.policy.observations import ObsSpec
from contracts.policy.unicycle import wheels
from fleet.testing import synthetic_recording
from services.learner import rewards as R
from services.learner.transitions import from_recording, from_sim, of_recording, transitions, unusable

SPEC = ObsSpec("boundary", 4)


def policy_recording(stop_reason: str, steps: int = 6, start_goal_m: float = 3.0, mode: str = "policy",
                     toward: str | None = None) -> bytes:
    """A recording of a straight drive toward the goal, with /policy steps (as a robot in policy
    mode writes them: the observation and the commanded wheels)."""
    w = RecordingWriter()
    t0, dt = 1_700_000_000_000_000_000, 100_000_000
    w.add("/goal", t0, pose_msg(t0, start_goal_m, 0.0, 0.0))
    for i in range(steps):
        t = t0 + i * dt
        x = 0.2 * i
        w.add("/pose", t, pose_msg(t, x, 0.0, 0.0))
        obs = np.tile([start_goal_m - x, 0.0, 1.0, 1.0, 1.0, 1.0], SPEC.history).tolist()
        w.add("/controls", t, {"timestamp": stamp(t), "left": 0.7, "right": 0.7})
        if mode == "policy":
            step = {"timestamp": stamp(t), "observation": obs, "action": [0.9, 0.8], "version": "v1"}
            w.add("/policy", t, step if toward is None else {**step, "toward": toward})
    meta = EpisodeMeta(request_id="q", claim_id="c", user="u", robot="r", mode=mode,
                       policy_version="v1" if mode == "policy" else "", task="t", stop_reason=stop_reason,
                       start_goal_m=start_goal_m, picked_up=False, steps=steps, started_ns=t0,
                       ended_ns=t0 + steps * dt)
    return w.finish(meta)


@pytest.mark.parametrize(
    ("reason", "bonus", "terminal"),
    [("goal_reached", 5.0, True), ("collision", -1.0, True), ("tracking_lost", -0.5, True),
     ("timeout", 0.0, False), ("operator_release", 0.0, False)],
)
def test_rewards_of_a_recording_for_each_stop_reason(reason: str, bonus: float, terminal: bool) -> None:
    log = from_recording(policy_recording(reason))
    assert log is not None and len(log) == 6 and log.stop_reason == reason
    t = transitions(log, SPEC)
    # the drive makes 0.2 m of progress per step; the last step has no pose after it (no progress)
    shaping = np.array([0.2] * 5 + [0.0]) * R.PROGRESS - R.TIME_PENALTY
    expected = shaping.copy()
    expected[-1] += bonus
    n = 6 if terminal else 5  # a cut-off episode's last step has no next observation: dropped
    np.testing.assert_allclose(t.reward, expected[:n], atol=1e-5)
    np.testing.assert_allclose(t.discount, [0.99] * (n - 1) + [0.0 if terminal else 0.99])
    # the residual is the commanded wheels minus the unicycle at the newest goal angle (0)
    np.testing.assert_allclose(t.action, np.broadcast_to([0.9, 0.8] - wheels(np.zeros(1)), (n, 2)), atol=1e-6)
    np.testing.assert_allclose(t.next_obs[:-1], t.obs[1:])


def test_tracking_lost_in_teleop_is_not_penalised() -> None:
    assert R.terminal_reward("tracking_lost", "teleop") == 0.0
    assert R.terminal_reward("tracking_lost", "policy") == -0.5


def test_a_recording_driven_toward_waypoints_is_another_policys_observations_for_one_toward_the_goal() -> None:
    toward_wp = ObsSpec("boundary", 4, toward="waypoints")
    data = policy_recording("goal_reached", toward="waypoints")
    assert of_recording(data, toward_wp) is not None
    assert of_recording(data, SPEC) is None
    assert unusable(from_recording(data), SPEC) == (
        "its goal features pointed at the waypoints, the policy's at the goal")
    old = policy_recording("goal_reached")  # recorded before the robots said which way: taken as either
    assert of_recording(old, SPEC) is not None and of_recording(old, toward_wp) is not None
    assert "numbers" in unusable(from_recording(old), ObsSpec("boundary", 8))


def test_teleop_recordings_have_no_policy_transitions() -> None:
    assert from_recording(synthetic_recording("u", "c", "q", stop_reason="goal_reached")) is None


@pytest.mark.parametrize(
    ("reason", "stop", "bonus"),
    [("goal", "goal_reached", 5.0), ("collision", "collision", -1.0), ("tracking_lost", "tracking_lost", -0.5),
     ("timeout", "timeout", 0)],
)
def test_a_sim_episode_takes_the_same_path(reason: str, stop: str, bonus: float) -> None:
    steps = 4
    obs = np.tile(np.array([2.0, 0.3, 1, 1, 1, 1], np.float32), (steps, SPEC.history))
    dist = [2.0, 1.9, 1.85, 1.9, 1.5]
    log = from_sim(obs, wheels(np.full(steps, 0.3)), dist, reason, obs[-1])
    assert log.stop_reason == stop
    t = transitions(log, SPEC)
    assert len(t) == steps  # the simulator has the observation after the last step
    assert t.reward.sum() == pytest.approx(dist[0] - dist[-1] - steps * R.TIME_PENALTY + bonus, abs=1e-5)
    np.testing.assert_allclose(t.action, 0.0, atol=1e-6)  # pure unicycle: no residual
    assert t.discount[-1] == pytest.approx(0.0 if stop != "timeout" else 0.99)


def test_progress_cannot_be_farmed() -> None:
    # back and forth nets nothing but the time penalty
    r = R.rewards(np.array([3.0, 2.0, 3.0, 2.0, 3.0]), "timeout")
    assert r.sum() == pytest.approx(-4 * R.TIME_PENALTY)
    assert math.isclose(R.rewards(np.array([1.0, 0.1]), "goal_reached")[0], 0.9 - R.TIME_PENALTY + 5.0, rel_tol=1e-6)
