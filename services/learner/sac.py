"""Soft Actor-Critic for the residual policy over the unicycle model, in one file (CleanRL-like).

The actor outputs residuals (dv_l, dv_r) that the caller adds to the unicycle commands of eq. 1;
the critics see the observation and that residual. Twin critics with target networks, a learned
entropy temperature. Everything the algorithm has to be told is in `SACConfig`.

Speed (bench/learner.py): at batch 256 an autograd update is mostly per-op overhead, so
`SAC.gradients` writes the forward and backward passes of the three losses out by hand (checked
against autograd in tests/learner/test_sac.py): the actor runs once on [s'; s], the critics once
on [(s, a); (s, a~)], weight gradients are taken only from the rows of their own loss, hidden
layers are oneDNN linears with the ReLU fused, and one fused-Adam kernel call per parameter group
steps everything. Matmuls may run in bf16 (`SACConfig.bf16`, CPU AMX units), with fp32 weights,
output layers, losses and optimiser state.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from services.learner.transitions import Returns

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
_FUSED_LINEAR = torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
#: Whether this CPU multiplies bf16 natively (AVX-512 BF16 or AMX). Without it oneDNN refuses bf16
#: and PyTorch's fallback is ~20x slower than fp32, so `SACConfig.bf16` then runs in fp32.
BF16_NATIVE = torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()


@dataclass
class SACConfig:
    hidden: int = 256  # width of both hidden layers, actor and critics
    gamma: float = 0.99  # per step; the transitions carry gamma^m (services.learner.transitions)
    n_step: int = 1  # rewards summed per transition before bootstrapping
    tau: float = 0.005  # Polyak step of the target critics
    batch_size: int = 256
    policy_lr: float = 3e-4
    q_lr: float = 1e-3
    alpha_lr: float = 1e-3
    init_alpha: float = 0.2
    target_entropy: float = -2.0  # -action_dim, as the SAC paper
    residual_scale: float = 1.0  # residual = residual_scale * tanh(actor output)
    # matmuls in bf16 (CPU AMX) where the CPU has it (BF16_NATIVE), else fp32; weights and losses stay fp32
    bf16: bool = False
    # Fine-tuning on a fleet's few, deterministic episodes: a behaviour-cloning pull of the actor's
    # actions toward the logged ones (TD3+BC, Fujimoto & Gu 2021) keeps it where the critic has data.
    bc_weight: float = 0.0
    # The deployed command never reverses: the camera looks ahead only, and half the shipped policy's
    # collisions were reversing blind (unicycle_policy.command; docs/learner.md has the figures).
    reverse_to_turn: bool = False

    def returns(self) -> Returns:
        return Returns(self.residual_scale, self.gamma, self.n_step)


def _linear_relu(x: Tensor, w: Tensor, b: Tensor) -> Tensor:
    """relu(x @ w + b), w [in, out]: oneDNN's linear with the ReLU fused where PyTorch has it
    (a separate ReLU pass costs about as much as the matmul at these sizes)."""
    if _FUSED_LINEAR:
        return torch.ops.mkldnn._linear_pointwise(x, w.t(), b.view(-1), "relu", [], "")
    return torch.addmm(b, x, w).relu_()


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

    def forward(self, obs: Tensor, act: Tensor) -> Tensor:
        """Q of both critics, [2, B] (`SAC.gradients` has its own copy of this pass)."""
        x = torch.cat((obs, act), -1).expand(2, -1, -1)
        ws, bs = list(self.weights), list(self.biases)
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
        self.bf16 = cfg.bf16 and BF16_NATIVE  # what the matmuls run in here
        if cfg.bf16 and not BF16_NATIVE:
            warnings.warn("SACConfig.bf16: this CPU has no native bf16 matmuls (AVX-512 BF16 or AMX); "
                          "running in fp32", stacklevel=2)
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
        self._params = [p for group in self.optimizer.param_groups for p in group["params"]]
        a = self.actor
        # the hidden layers' weights in the matmul dtype: bf16 copies refreshed by one foreach copy
        # per update (the output layers stay fp32)
        self._hidden = [a.net[0].weight, a.net[0].bias, a.net[2].weight, a.net[2].bias, *self.critic.weights[:2],
                        *self.critic.biases[:2], *self.target.weights[:2], *self.target.biases[:2]]
        self._lowp = [torch.empty_like(p, dtype=torch.bfloat16) for p in self._hidden] if self.bf16 else self._hidden

    def update(self, obs: Tensor, act: Tensor, rew: Tensor, next_obs: Tensor, discount: Tensor,
               train_actor: bool = True) -> dict[str, Tensor]:
        """One gradient step on a batch; returns the losses (detached tensors: reading them as
        floats every step would cost a sync the loop does not need). `train_actor=False` steps
        the critics alone (fitting a pretrained critic to new dynamics before the actor follows it)."""
        # inference mode: no autograd bookkeeping on any op (a few % of an update)
        with torch.inference_mode():
            losses, grads = self.gradients(obs, act, rew, next_obs, discount, train_actor)
            self._adam_step(grads)
            torch._foreach_lerp_(self._targets, self._online, self.config.tau)
        return losses

    def update_flops(self) -> int:
        """The matmul FLOPs (2 per multiply-add) of one `update` at the config's batch size, as
        `gradients` runs them: nearly all of its arithmetic, and on a CPU what bounds its speed
        (bench/learner.py sets them against the machine's matmul rate)."""
        B, D, A, H = self.config.batch_size, self.obs_dim, self.act_dim, self.config.hidden

        def mm(m: int, k: int, n: int) -> int:
            return 2 * m * k * n

        actor = mm(2 * B, D, H) + mm(2 * B, H, H) + mm(2 * B, H, 2 * A)  # on [s'; s]
        targets = 2 * (mm(B, D + A, H) + mm(B, H, H) + mm(B, H, 1))
        critics = 2 * (mm(B, D, H) + mm(2 * B, A, H) + mm(2 * B, H, H) + mm(2 * B, H, 1))
        critics_back = 2 * (mm(H, B, 1) + mm(B, H, H) + mm(H, B, H) + mm(D + A, B, H))
        action_back = mm(B, H, H) + mm(B, H, A)  # each (s, a~) row through its smaller critic
        actor_back = mm(2 * A, B, H) + mm(B, 2 * A, H) + mm(H, B, H) + mm(B, H, H) + mm(H, B, D)
        return actor + targets + critics + critics_back + action_back + actor_back

    def _adam_step(self, grads: list[Tensor | None]) -> None:
        """`self.optimizer.step()` with these gradients, without its per-call Python bookkeeping
        (~0.4 ms here, near a tenth of an update): the fused Adam kernel it runs (fused=True), on the
        optimizer's own state, which its state_dict keeps. Parameters with no gradient do not move."""
        opt, calls, i = self.optimizer, [], 0
        for group in opt.param_groups:
            params, group_grads = group["params"], grads[i : i + len(group["params"])]
            i += len(params)
            if any(g is None for g in group_grads):
                continue  # a group is trained whole or not at all (train_actor)
            if group["amsgrad"] or group["maximize"] or any(p not in opt.state for p in params):
                # the first step creates the state (and options the call below does not pass)
                for p, g in zip(self._params, grads, strict=True):
                    p.grad = g
                opt.step()
                opt.zero_grad(set_to_none=True)
                return
            calls.append((group, params, group_grads, [opt.state[p] for p in params]))
        torch._foreach_add_([st["step"] for *_, states in calls for st in states], 1)
        for group, params, group_grads, states in calls:
            beta1, beta2 = group["betas"]
            torch._fused_adam_(params, group_grads, [st["exp_avg"] for st in states],
                               [st["exp_avg_sq"] for st in states], [], [st["step"] for st in states],
                               lr=group["lr"], beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"],
                               eps=group["eps"], amsgrad=False, maximize=False)

    @torch.no_grad()
    def gradients(self, obs: Tensor, act: Tensor, rew: Tensor, next_obs: Tensor, discount: Tensor,
                  train_actor: bool = True, noise: Tensor | None = None
                  ) -> tuple[dict[str, Tensor], list[Tensor | None]]:
        """The losses of one update and the gradients of their sum, by hand (no autograd).

        Returns the gradients of critic, actor (None unless train_actor) and log_alpha (likewise),
        in `self.optimizer`'s parameter order. The losses are SAC's (as CleanRL):
            q_loss     = sum_i mean (Q_i(s, a) - (r + discount (min_i Q'_i(s', a') - alpha logp(a'|s'))))^2
            actor_loss = mean (alpha logp(a~|s) - min_i Q_i(s, a~))  [+ bc_weight mean |a~ - a|^2]
            alpha_loss = -mean log_alpha (logp(a~|s) + target_entropy)
        each reaching only its own parameters. Written out because at batch 256 an autograd update
        is mostly per-op overhead: here the actor runs once on [s'; s] and the critic once on
        [(s, a); (s, a~)] (the targets once on (s', a')), weight gradients use only the rows of
        their own loss, and in bf16 every weight is cast once. The -eps^2/2 term of logp has no
        gradient ((u - mean) / std is the draw eps itself), as autograd finds too. `noise`: the Gaussian draws
        [2B, act_dim] (s' rows, then s rows), for tests.
        """
        cfg, B, D = self.config, obs.shape[0], self.obs_dim
        dt = torch.bfloat16 if self.bf16 else torch.float32
        relu_grad = torch.ops.aten.threshold_backward
        actor = self.actor
        if self.bf16:
            torch._foreach_copy_(self._lowp, self._hidden)
        aw1, ab1, aw2, ab2, cw0, cw1, cb0, cb1, tw0, tw1, tb0, tb1 = self._lowp
        # the output layers (actor heads, critics' last layer) in fp32: they are tiny, and Q is
        # compared with rewards of ~0.01 per step, finer than bf16's 3 significant digits
        hw = torch.cat((actor.mean.weight, actor.log_std.weight))  # [2 act_dim, H]
        hb = torch.cat((actor.mean.bias, actor.log_std.bias))
        cw2, cb2 = self.critic.weights[2], self.critic.biases[2]
        tw2, tb2 = self.target.weights[2], self.target.biases[2]
        alpha = self.log_alpha.exp()

        # actor on [s'; s] (in that order the draws are those of sampling s' then s), the squashed
        # Gaussian sample and its log-probability
        s2 = torch.cat((next_obs, obs)).to(dt)
        nxt, cur = slice(0, B), slice(B, 2 * B)
        ha1 = _linear_relu(s2, aw1.t(), ab1)
        ha2 = _linear_relu(ha1, aw2.t(), ab2)
        ha2f = ha2.float()
        mean, t = torch.addmm(hb, ha2f, hw.t()).chunk(2, -1)
        t = t.tanh()
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (t + 1)
        std = log_std.exp()
        eps = torch.randn_like(mean) if noise is None else noise
        y = torch.tanh(mean + std * eps)
        squash = cfg.residual_scale * (1 - y * y) + 1e-6
        logp = (-0.5 * eps * eps - log_std - torch.log(squash)).sum(-1) - 0.5 * math.log(2 * math.pi) * self.act_dim
        a = cfg.residual_scale * y
        a_pi, logp_pi, next_logp = a[cur], logp[cur], logp[nxt]

        # targets: min of the target critics at (s', a'); the twin critics one after the other
        # (two mm per layer with the ReLU fused are faster than one bmm and a separate ReLU)
        a_lo = a.to(dt)
        xt = torch.cat((s2[nxt], a_lo[nxt]), -1)  # from the cast s2: bf16 casts are not cheap on this CPU
        q_next = torch.stack([
            torch.addmm(tb2[i], _linear_relu(_linear_relu(xt, tw0[i], tb0[i]), tw1[i], tb1[i]).float(), tw2[i])
            for i in range(2)
        ]).squeeze(-1).min(0).values
        target = rew + discount * (q_next - alpha * next_logp)

        # critics at [(s, a); (s, a~)]: the first layer's observation part once for both halves
        s_lo, acts = s2[cur], torch.cat((act.to(dt), a_lo[cur]))
        h1 = []
        for i in range(2):
            z = torch.addmm(cb0[i], acts, cw0[i][D:])
            z.view(2, B, -1).add_(s_lo @ cw0[i][:D])
            h1.append(z.relu_())
        h2 = [_linear_relu(h1[i], cw1[i], cb1[i]) for i in range(2)]
        h2f = [h.float() for h in h2]
        q_all = torch.stack([torch.addmm(cb2[i], h2f[i], cw2[i]) for i in range(2)]).squeeze(-1)  # [2, 2B]
        q, q_pi = q_all[:, :B], q_all[:, B:]
        td = q - target
        q_loss = td.pow(2).mean(1).sum()
        q_pi_min, which = q_pi.min(0)
        actor_loss = (alpha * logp_pi - q_pi_min).mean()
        if cfg.bc_weight:
            actor_loss = actor_loss + cfg.bc_weight * (a_pi - act).pow(2).sum(-1).mean()
        losses = {"q_loss": q_loss, "actor_loss": actor_loss, "alpha": alpha}

        # critic backward: dL/dQ is the TD error on the (s, a) rows, from which the critics' weight
        # gradients come; the actor's loss reaches each critic only on the (s, a~) rows where it is
        # the smaller one (dL/dQ = -1/B there), and only the action input's gradient is needed
        dq = td * (2.0 / B)
        xc = torch.cat((s_lo, acts[:B]), -1)
        g0, g1 = torch.empty_like(cw0), torch.empty_like(cw1)
        gb0, gb1 = torch.empty_like(cb0), torch.empty_like(cb1)
        g2 = torch.empty_like(cw2)
        da = torch.zeros_like(a_pi)
        for i in range(2):
            torch.mm(h2f[i][:B].t(), dq[i, :, None], out=g2[i])
            # in fp32 (faster than bf16 elementwise on this CPU), on the fp32 h2 the output layer used
            dz2 = relu_grad(torch.outer(dq[i], cw2[i][:, 0]), h2f[i][:B], 0).to(dt)
            dz1 = relu_grad(dz2 @ cw1[i].t(), h1[i][:B], 0)
            torch.mm(h1[i][:B].t(), dz2, out=g1[i])
            torch.mm(xc.t(), dz1, out=g0[i])
            torch.sum(dz2, 0, keepdim=True, out=gb1[i])
            torch.sum(dz1, 0, keepdim=True, out=gb0[i])
            if train_actor:
                mine = (which == i).nonzero().squeeze(1)
                pi_rows = mine + B
                dz2 = relu_grad(cw2[i][:, 0].mul(-1.0 / B).expand(len(mine), -1), h2f[i][pi_rows], 0).to(dt)
                dz1 = relu_grad(dz2 @ cw1[i].t(), h1[i][pi_rows], 0)
                da.index_add_(0, mine, (dz1 @ cw0[i][D:].t()).float())
        critic_grads = [g0.float(), g1.float(), g2, gb0.float(), gb1.float(), dq[:, None, :].sum(2, keepdim=True)]
        if not train_actor:
            return losses, [*critic_grads, *(None for _ in actor.parameters()), None]

        # actor backward through the critics' action input, the squashing and the heads
        if cfg.bc_weight:
            da += (2.0 * cfg.bc_weight / B) * (a_pi - act)
        dlogp = alpha / B
        y_pi = y[cur]
        dy = cfg.residual_scale * (da + dlogp * 2 * y_pi / squash[cur])
        du = dy * (1 - y_pi * y_pi)  # = dL/dmean
        # d/d(log_std head output): through u = mean + std eps, the -log_std of logp, the soft clamp
        dls = (du * std[cur] * eps[cur] - dlogp) * (0.5 * (LOG_STD_MAX - LOG_STD_MIN)) * (1 - t[cur] * t[cur])
        dh = torch.cat((du, dls), -1)  # [B, 2 act_dim]
        gh = dh.t() @ ha2f[cur]
        dz2a = relu_grad((dh @ hw).to(dt), ha2[cur], 0)
        ga2 = dz2a.t() @ ha1[cur]
        dz1a = relu_grad(dz2a @ aw2, ha1[cur], 0)
        ga1 = dz1a.t() @ s2[cur]
        gm, gs = gh.chunk(2, 0)
        gbm, gbs = dh.sum(0).chunk(2)
        actor_grads = [ga1.float(), dz1a.sum(0).float(), ga2.float(), dz2a.sum(0).float(), gm, gbm, gs, gbs]
        alpha_grad = -(logp_pi + cfg.target_entropy).mean()
        return losses, [*critic_grads, *actor_grads, alpha_grad]

    def checkpoint(self) -> dict:
        return {
            "config": asdict(self.config),
            "obs_dim": self.obs_dim,
            "model": self.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }

    @classmethod
    def from_checkpoint(cls, ckpt: dict, config: SACConfig | None = None) -> SAC:
        """From `checkpoint()`; a shipped sac.pt has the networks only (a fresh optimiser then).
        `config` replaces the saved one (same network sizes), learning rates included."""
        config = config or SACConfig(**ckpt["config"])
        sac = cls(ckpt["obs_dim"], config)
        sac.load_state_dict(ckpt["model"])
        if "optimizer" in ckpt:
            sac.optimizer.load_state_dict(ckpt["optimizer"])  # its learning rates too: back to the config's
            sac.scale_learning_rates(1.0)
        return sac

    def scale_learning_rates(self, factor: float) -> None:
        """Set the optimiser's learning rates to `factor` times the config's."""
        cfg = self.config
        for group, lr in zip(self.optimizer.param_groups, (cfg.q_lr, cfg.policy_lr, cfg.alpha_lr), strict=True):
            group["lr"] = lr * factor
