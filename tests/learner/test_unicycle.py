import math

import numpy as np

from contracts.policy.observations import History, ObsSpec
from contracts.policy.unicycle import UnicyclePolicy, wheels
from sim import unicycle


def test_eq1_at_known_headings() -> None:
    r = 1 / math.sqrt(2)
    # straight ahead: both forward; goal to the left: turn left on the spot; behind: backward
    np.testing.assert_allclose(wheels(np.array([0.0, math.pi / 2, -math.pi / 2, math.pi])),
                               [[r, r], [-r, r], [r, -r], [-r, -r]], atol=1e-6)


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
