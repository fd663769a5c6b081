import math

import numpy as np

from services.learner.observations import History, ObsSpec
from services.learner.unicycle_policy import UnicyclePolicy, command, wheels
from sim import unicycle


def test_eq1_at_known_headings() -> None:
    r = 1 / math.sqrt(2)
    # straight ahead: both forward; goal to the left: turn left on the spot; behind: backward
    np.testing.assert_allclose(wheels(np.array([0.0, math.pi / 2, -math.pi / 2, math.pi])),
                               [[r, r], [-r, r], [r, -r], [-r, -r]], atol=1e-6)


def test_command_floors_the_forward_speed_and_keeps_the_turn() -> None:
    r = 1 / math.sqrt(2)
    behind, ahead_left = np.array([math.pi, 3 * math.pi / 4]), np.zeros((2, 2), np.float32)
    # no limit: eq. 1 plus the residual, clipped
    np.testing.assert_allclose(command(behind, ahead_left), [[-r, -r], [-1, 0]], atol=1e-6)
    np.testing.assert_allclose(command(np.zeros(1), np.array([[0.5, 0.5]])), [[1, 1]], atol=1e-6)
    # never backwards: a goal behind stops the wheels, one behind and left turns left on the spot
    np.testing.assert_allclose(command(behind, ahead_left, 0.0), [[0, 0], [-0.5, 0.5]], atol=1e-6)
    # a partial floor: forward speed -0.25 at most backwards, the turn as it was
    np.testing.assert_allclose(command(behind[1:], ahead_left[1:], 0.25), [[-0.75, 0.25]], atol=1e-6)
    # forward commands are left alone
    rng = np.random.default_rng(0)
    alpha, res = rng.uniform(-0.5, 0.5, 50), rng.uniform(0, 0.2, (50, 2))
    np.testing.assert_allclose(command(alpha, res, 0.0), command(alpha, res), atol=1e-6)


def test_vectorised_equals_sim_unicycle() -> None:
    alphas = np.linspace(-math.pi, math.pi, 101)
    np.testing.assert_allclose(wheels(alphas), [unicycle.wheels(a) for a in alphas], atol=1e-6)


def test_policy_uses_the_newest_frame() -> None:
    spec = ObsSpec("boundary", 4)
    h = History(spec)
    h.reset(spec.frame(np.array([[3.0, 0.0]]), np.ones((1, 4))))
    obs = h.push(spec.frame(np.array([[3.0, 1.0]]), np.ones((1, 4))))
    assert obs.shape == (1, spec.dim)
    np.testing.assert_allclose(UnicyclePolicy(spec)(obs), [unicycle.wheels(1.0)], atol=1e-6)


def test_history_stacks_oldest_first_and_restarts_per_env() -> None:
    spec = ObsSpec("rays", 1, history=3)
    h = History(spec, 2)
    f = lambda v: spec.frame(np.array([[v, 0.0], [v + 10, 0.0]]), np.zeros((2, 1)))  # noqa: E731
    h.reset(f(1.0))
    h.push(f(2.0))
    obs = h.push(f(3.0))
    np.testing.assert_allclose(obs[0, :: spec.frame_dim], [1.0, 2.0, 3.0])
    # distance is clipped to MAX_GOAL_DISTANCE = 5 m
    np.testing.assert_allclose(obs[1, :: spec.frame_dim], [5.0, 5.0, 5.0])
    obs = h.reset(f(4.0), which=np.array([True, False]))
    np.testing.assert_allclose(obs[0, :: spec.frame_dim], [4.0, 4.0, 4.0])
    np.testing.assert_allclose(obs[1, :: spec.frame_dim], [5.0, 5.0, 5.0])
