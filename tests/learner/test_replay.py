import numpy as np
import pytest
import torch

from services.learner.replay import ReplayBuffer
from services.learner.transitions import Transitions


def batch(start: int, n: int, dim: int = 3) -> Transitions:
    v = np.arange(start, start + n, dtype=np.float32)
    return Transitions(np.repeat(v[:, None], dim, 1), np.stack([v, -v], 1), v, v[:, None] + np.zeros(dim, np.float32),
                       (v % 2).astype(np.float32))


def test_ring_overwrites_the_oldest() -> None:
    buf = ReplayBuffer(5, 3)
    buf.add(batch(0, 3))
    assert len(buf) == 3
    buf.add(batch(3, 4))  # 0..6 into 5 slots: 5 and 6 overwrite 0 and 1
    assert len(buf) == 5 and buf.pos == 2
    assert sorted(buf.reward.tolist()) == [2, 3, 4, 5, 6]
    assert buf.obs[0].tolist() == [5, 5, 5]


def test_sample_is_consistent_and_seeded() -> None:
    buf = ReplayBuffer(100, 3, seed=7)
    buf.add(batch(0, 50))
    obs, act, rew, next_obs, discount = buf.sample(32)
    assert obs.shape == (32, 3) and act.shape == (32, 2) and rew.shape == (32,) and discount.shape == (32,)
    # every field of a sampled row comes from the same transition
    torch.testing.assert_close(obs[:, 0], rew)
    torch.testing.assert_close(act[:, 1], -rew)
    torch.testing.assert_close(discount, rew % 2)
    torch.testing.assert_close(next_obs[:, 2], rew)
    assert rew.max() < 50
    again = ReplayBuffer(100, 3, seed=7)
    again.add(batch(0, 50))
    torch.testing.assert_close(again.sample(32)[2], rew)


def test_errors() -> None:
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(4, 3).sample(2)
    with pytest.raises(ValueError, match="do not fit"):
        ReplayBuffer(4, 3).add(batch(0, 5))
