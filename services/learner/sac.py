"""Soft Actor-Critic for the residual policy over the unicycle model, in one file (CleanRL-like).

The actor outputs residuals (dv_l, dv_r) that the caller adds to the unicycle commands of eq. 1;
the critics see the observation and that residual. Twin critics with target networks, a learned
entropy temperature. Everything the algorithm has to be told is in `SACConfig`.

Speed (bench/learner.py): one update is mostly per-op overhead at these sizes, so the twin critics
are one batched network (weights [2, in, out], one `baddbmm` per layer for both), and critic,
actor and temperature are trained by ONE backward pass of the sum of their losses and ONE Adam step
(the actor's loss sees the critics through detached weights, the temperature's loss a detached
log-probability, so each loss still reaches only its own parameters). Matmuls may run in bf16
(`SACConfig.bf16`, CPU AMX units), with fp32 weights, losses and optimiser state.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


@dataclass
class SACConfig:
    hidden: int = 256  # width of both hidden layers, actor and critics
    gamma: float = 0.99
    tau: float = 0.005  # Polyak step of the target critics
    batch_size: int = 256
    policy_lr: float = 3e-4
    q_lr: float = 1e-3
    alpha_lr: float = 1e-3
    init_alpha: float = 0.2
    target_entropy: float = -2.0  # -action_dim, as the SAC paper
    residual_scale: float = 1.0  # residual = residual_scale * tanh(actor output)
    bf16: bool = False  # matmuls in bf16 autocast (CPU AMX); weights and losses stay fp32
    # Fine-tuning on a fleet's few, deterministic episodes: a behaviour-cloning pull of the actor's
    # actions toward the logged ones (TD3+BC, Fujimoto & Gu 2021) keeps it where the critic has data.
    bc_weight: float = 0.0


def _uniform_(t: Tensor, fan_in: int) -> Tensor:
    # nn.Linear's default initialisation
    bound = 1 / math.sqrt(fan_in)
    return nn.init.uniform_(t, -bound, bound)


class Actor(nn.Module):
    """obs -> squashed Gaussian over the residual (dv_l, dv_r)."""

    def __init__(self, obs_dim: int, hidden: int = 256, residual_scale: float = 1.0, act_dim: int = 2) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.mean = nn.Linear(hidden, act_dim)
        self.log_std = nn.Linear(hidden, act_dim)
        self.residual_scale = residual_scale

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        h = self.net(obs)
        # the heads in fp32 under bf16 autocast: they are tiny, and their outputs need the precision
        with torch.autocast("cpu", enabled=False):
            h = h.float()
            mean, log_std = self.mean(h), torch.tanh(self.log_std(h))
        # CleanRL's soft clamp of the log std into [LOG_STD_MIN, LOG_STD_MAX]
        return mean, LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)

    def sample(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """A residual drawn from the policy, and its log-probability [B]."""
        mean, log_std = self(obs)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        y = torch.tanh(u)
        # Gaussian log-density of u, then the change of variables through tanh and the scale
        logp = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        logp = logp - (torch.log(self.residual_scale * (1 - y.pow(2)) + 1e-6)).sum(-1)
        return self.residual_scale * y, logp

    def deterministic(self, obs: Tensor) -> Tensor:
        """The residual the robots execute: the squashed mean."""
        return self.residual_scale * torch.tanh(self(obs)[0])


class TwinCritic(nn.Module):
    """Two Q networks as one: weights [2, in, out], so each layer is one batched matmul for both."""

    def __init__(self, obs_dim: int, act_dim: int = 2, hidden: int = 256) -> None:
        super().__init__()
        sizes = [obs_dim + act_dim, hidden, hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            self.weights.append(nn.Parameter(_uniform_(torch.empty(2, fan_in, fan_out), fan_in)))
            self.biases.append(nn.Parameter(_uniform_(torch.empty(2, 1, fan_out), fan_in)))

    def forward(self, obs: Tensor, act: Tensor, detach: bool = False) -> Tensor:
        """Q of both critics, [2, B]. detach=True: gradients reach the inputs, not the weights
        (the actor's loss)."""
        x = torch.cat((obs, act), -1).expand(2, -1, -1)
        ws, bs = list(self.weights), list(self.biases)
        if detach:
            ws, bs = [w.detach() for w in ws], [b.detach() for b in bs]
        for w, b in zip(ws[:-1], bs[:-1], strict=True):
            x = torch.relu(torch.baddbmm(b, x, w))
        # the output layer in fp32 under bf16 autocast: Q is compared with rewards of ~0.01 per
        # step, finer than bf16's 3 significant digits
        with torch.autocast("cpu", enabled=False):
            return torch.baddbmm(bs[-1], x.float(), ws[-1]).squeeze(-1)


class SAC(nn.Module):
    def __init__(self, obs_dim: int, config: SACConfig | None = None, act_dim: int = 2) -> None:
        super().__init__()
        cfg = self.config = config or SACConfig()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.actor = Actor(obs_dim, cfg.hidden, cfg.residual_scale, act_dim)
        self.critic = TwinCritic(obs_dim, act_dim, cfg.hidden)
        self.target = TwinCritic(obs_dim, act_dim, cfg.hidden)
        self.target.load_state_dict(self.critic.state_dict())
        self.target.requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(cfg.init_alpha)))
        self.optimizer = torch.optim.Adam(
            [
                {"params": list(self.critic.parameters()), "lr": cfg.q_lr},
                {"params": list(self.actor.parameters()), "lr": cfg.policy_lr},
                {"params": [self.log_alpha], "lr": cfg.alpha_lr},
            ],
            fused=True,
        )
        self._online = list(self.critic.parameters())
        self._targets = list(self.target.parameters())

    def update(self, obs: Tensor, act: Tensor, rew: Tensor, next_obs: Tensor, done: Tensor,
               train_actor: bool = True) -> dict[str, Tensor]:
        """One gradient step on a batch; returns the losses (detached tensors: reading them as
        floats every step would cost a sync the loop does not need). `train_actor=False` steps
        the critics alone (fitting a pretrained critic to new dynamics before the actor follows it)."""
        cfg = self.config
        alpha = self.log_alpha.exp().detach()
        with torch.autocast("cpu", torch.bfloat16, enabled=cfg.bf16):
            with torch.no_grad():
                next_a, next_logp = self.actor.sample(next_obs)
                q_next = self.target(next_obs, next_a).min(0).values.float() - alpha * next_logp.float()
                target = rew + cfg.gamma * (1.0 - done) * q_next
            q = self.critic(obs, act).float()
            q_loss = (q - target).pow(2).mean(1).sum()
            a, logp = self.actor.sample(obs)
            logp = logp.float()
            q_pi = self.critic(obs, a, detach=True).min(0).values.float()
        actor_loss = (alpha * logp - q_pi).mean()
        if cfg.bc_weight:
            actor_loss = actor_loss + cfg.bc_weight * (a.float() - act).pow(2).sum(-1).mean()
        alpha_loss = -(self.log_alpha * (logp.detach() + cfg.target_entropy)).mean()
        self.optimizer.zero_grad(set_to_none=True)
        (q_loss + actor_loss + alpha_loss if train_actor else q_loss).backward()
        self.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._targets, self._online, cfg.tau)
        return {"q_loss": q_loss.detach(), "actor_loss": actor_loss.detach(), "alpha": alpha}

    def checkpoint(self) -> dict:
        return {
            "config": asdict(self.config),
            "obs_dim": self.obs_dim,
            "model": self.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }

    @classmethod
    def from_checkpoint(cls, ckpt: dict) -> SAC:
        sac = cls(ckpt["obs_dim"], SACConfig(**ckpt["config"]))
        sac.load_state_dict(ckpt["model"])
        sac.optimizer.load_state_dict(ckpt["optimizer"])
        return sac
