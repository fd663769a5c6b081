"""A uniform replay buffer: preallocated torch tensors, a ring that overwrites the oldest."""

from __future__ import annotations

import torch

from services.learner.transitions import Transitions


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, act_dim: int = 2, seed: int = 0) -> None:
        self.capacity = capacity
        self.obs = torch.zeros(capacity, obs_dim)
        self.next_obs = torch.zeros(capacity, obs_dim)
        self.action = torch.zeros(capacity, act_dim)
        self.reward = torch.zeros(capacity)
        self.discount = torch.zeros(capacity)
        self.pos = 0  # next slot to write
        self.size = 0
        self.generator = torch.Generator().manual_seed(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, t: Transitions) -> None:
        n = len(t)
        if n > self.capacity:
            raise ValueError(f"{n} transitions do not fit a buffer of {self.capacity}")
        idx = (torch.arange(n) + self.pos) % self.capacity
        self.obs[idx] = torch.from_numpy(t.obs)
        self.next_obs[idx] = torch.from_numpy(t.next_obs)
        self.action[idx] = torch.from_numpy(t.action)
        self.reward[idx] = torch.from_numpy(t.reward)
        self.discount[idx] = torch.from_numpy(t.discount)
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        """(obs, action, reward, next_obs, discount), drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("sample from an empty replay buffer")
        i = torch.randint(self.size, (batch_size,), generator=self.generator)
        return self.obs[i], self.action[i], self.reward[i], self.next_obs[i], self.discount[i]
