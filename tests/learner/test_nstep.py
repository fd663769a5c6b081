"""n-step returns (SACConfig.n_step): each transition sums up to n discounted rewards and
bootstraps from the observation after them, for simulated episodes and recordings alike."""

import numpy as np
import pytest

from contracts.policy.observations import ObsSpec
from services.learner import rewards as R
from services.learner.transitions import EpisodeLog, Returns, transitions

SPEC = ObsSpec("boundary", 2)
GAMMA = 0.9  # far from 1, so that a wrong power shows


def log_of(steps: int, reason: str, final: bool) -> EpisodeLog:
    """An episode whose observations are numbered (row t holds t), its goal distances irregular."""
    obs = np.repeat(np.arange(steps, dtype=np.float32)[:, None], SPEC.dim, 1)
    dist = 3.0 - np.cumsum(np.r_[0.0, np.linspace(0.05, 0.3, steps)])
    last = np.full(SPEC.dim, steps, np.float32) if final else None
    return EpisodeLog(obs, np.zeros((steps, 2), np.float32), dist, reason, "policy", last)


def reference(log: EpisodeLog, n: int) -> list[tuple[float, float, float]]:
    """(return, row after the window, discount) per transition, by the textbook loop."""
    r = R.rewards(log.goal_distance, log.stop_reason, log.mode)
    steps, terminal, final = len(log), log.stop_reason in R.TERMINAL, log.final_observation is not None
    # an observation after step t exists for t < steps - 1, and for the last step if the log has it
    usable = steps if terminal or final else steps - 1
    out = []
    for t in range(usable):
        m = 1
        while m < n and t + m < steps and (t + m < steps - 1 or terminal or final):
            m += 1
        ret = sum(GAMMA**k * r[t + k] for k in range(m))
        ends = terminal and t + m == steps
        out.append((ret, float(min(t + m, steps)), 0.0 if ends else GAMMA**m))
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 7])
@pytest.mark.parametrize(("reason", "final"), [("goal_reached", True), ("collision", False), ("timeout", True),
                                               ("timeout", False), ("operator_release", False)])
@pytest.mark.parametrize("steps", [1, 2, 5])
def test_n_step_transitions_equal_the_textbook_sums(n: int, reason: str, final: bool, steps: int) -> None:
    log = log_of(steps, reason, final)
    t = transitions(log, SPEC, Returns(gamma=GAMMA, n_step=n))
    ref = reference(log, n)
    assert len(t) == len(ref)
    if not ref:
        return
    ret, after, discount = map(np.asarray, zip(*ref, strict=True))
    np.testing.assert_allclose(t.reward, ret, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(t.discount, discount, rtol=1e-6)
    # the bootstrap observation is the one after the window (a terminal window's is never used)
    live = discount > 0
    np.testing.assert_array_equal(t.next_obs[live, 0], after[live])


def test_one_step_is_the_plain_td_target() -> None:
    log = log_of(5, "timeout", final=True)
    t = transitions(log, SPEC, Returns(gamma=GAMMA))
    np.testing.assert_allclose(t.reward, R.rewards(log.goal_distance, "timeout"), atol=1e-6)
    np.testing.assert_allclose(t.discount, GAMMA)
    np.testing.assert_array_equal(t.next_obs[:, 0], np.arange(1, 6))


def test_a_horizon_below_one_is_refused() -> None:
    with pytest.raises(ValueError, match="n_step"):
        transitions(log_of(3, "goal_reached", True), SPEC, Returns(n_step=0))
