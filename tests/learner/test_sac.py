import math

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from services.learner import sac as sac_module
from services.learner.sac import BF16_NATIVE, SAC, SACConfig

OBS = 12


def fixed_batch(n: int = 256) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(n, OBS, generator=g)
    act = torch.rand(n, 2, generator=g) * 2 - 1
    rew = torch.randn(n, generator=g)
    discount = 0.99 * (torch.rand(n, generator=g) >= 0.1).float()  # a tenth end the task
    return obs, act, rew, torch.randn(n, OBS, generator=g), discount


def critic_loss(sac: SAC, batch: tuple[torch.Tensor, ...]) -> float:
    """The critic loss of `update`, with the same noise for every call."""
    obs, act, rew, next_obs, discount = batch
    torch.manual_seed(1)
    with torch.no_grad():
        next_a, next_logp = sac.actor.sample(next_obs)
        alpha = sac.log_alpha.exp()
        target = rew + discount * (sac.target(next_obs, next_a).min(0).values - alpha * next_logp)
        return float((sac.critic(obs, act) - target).pow(2).mean(1).sum())


def test_one_update_lowers_the_critic_loss_on_a_fixed_batch() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=64))
    batch = fixed_batch()
    before = critic_loss(sac, batch)
    sac.update(*batch)
    assert critic_loss(sac, batch) < before


def test_update_moves_every_part() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=32, tau=0.5))
    actor0 = [p.clone() for p in sac.actor.parameters()]
    target0 = [p.clone() for p in sac.target.parameters()]
    alpha0 = float(sac.log_alpha)
    out = sac.update(*fixed_batch())
    assert set(out) == {"q_loss", "actor_loss", "alpha"}
    assert all(not torch.equal(a, b) for a, b in zip(actor0, sac.actor.parameters(), strict=True))
    # Polyak: the targets moved halfway (tau = 0.5) toward the updated critics
    for t0, t, c in zip(target0, sac.target.parameters(), sac.critic.parameters(), strict=True):
        torch.testing.assert_close(t, t0 + 0.5 * (c - t0))
    assert float(sac.log_alpha) != alpha0


def test_twin_critics_are_two_networks() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=16))
    obs, act = fixed_batch(8)[:2]
    q = sac.critic(obs, act)
    assert q.shape == (2, 8) and not torch.allclose(q[0], q[1])
    # critic 0 alone, as a plain MLP from its slice of the weights
    w, b = sac.critic.weights, sac.critic.biases
    x = torch.cat((obs, act), -1)
    x = torch.relu(x @ w[0][0] + b[0][0])
    x = torch.relu(x @ w[1][0] + b[1][0])
    torch.testing.assert_close(q[0], (x @ w[2][0] + b[2][0]).squeeze(-1))


def test_residuals_are_bounded_and_log_probs_finite() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=16, residual_scale=0.5))
    a, logp = sac.actor.sample(torch.randn(64, OBS) * 10)
    assert a.abs().max() <= 0.5 and torch.isfinite(logp).all()
    assert sac.actor.deterministic(torch.randn(3, OBS)).abs().max() <= 0.5


@pytest.mark.skipif(not BF16_NATIVE, reason="this CPU has no native bf16 matmuls: SACConfig.bf16 runs in fp32")
def test_bf16_update_keeps_fp32_weights_and_learns() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=64, bf16=True))
    batch = fixed_batch()
    before = critic_loss(sac, batch)
    for _ in range(5):
        sac.update(*batch)
    assert all(p.dtype == torch.float32 for p in sac.parameters())
    assert critic_loss(sac, batch) < before


@pytest.mark.skipif(BF16_NATIVE, reason="this CPU has native bf16 matmuls")
def test_bf16_without_native_support_runs_in_fp32_and_says_so() -> None:
    with pytest.warns(UserWarning, match="no native bf16"):
        sac = SAC(OBS, SACConfig(hidden=16, bf16=True))
    assert not sac.bf16
    sac.update(*fixed_batch())  # oneDNN would refuse a bf16 matmul here


def test_checkpoint_round_trip() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=16))
    sac.update(*fixed_batch())
    again = SAC.from_checkpoint(sac.checkpoint())
    obs = torch.randn(4, OBS)
    torch.testing.assert_close(again.actor.deterministic(obs), sac.actor.deterministic(obs))
    assert again.optimizer.state_dict()["state"].keys() == sac.optimizer.state_dict()["state"].keys()


def autograd_reference(sac: SAC, batch: tuple[torch.Tensor, ...], noise: torch.Tensor,
                       train_actor: bool = True) -> list[torch.Tensor | None]:
    """The gradients of SAC's losses by autograd through Actor and TwinCritic (the losses as
    `SAC.gradients` documents them), with the same Gaussian draws."""
    obs, act, rew, next_obs, discount = batch
    cfg, n = sac.config, obs.shape[0]

    def sample(o: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = sac.actor(o)
        std = log_std.exp()
        u = mean + std * eps
        y = torch.tanh(u)
        logp = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        return cfg.residual_scale * y, logp - torch.log(cfg.residual_scale * (1 - y.pow(2)) + 1e-6).sum(-1)

    alpha = sac.log_alpha.exp().detach()
    with torch.no_grad():
        next_a, next_logp = sample(next_obs, noise[:n])
        target = rew + discount * (sac.target(next_obs, next_a).min(0).values - alpha * next_logp)
    q_loss = (sac.critic(obs, act) - target).pow(2).mean(1).sum()
    a, logp = sample(obs, noise[n:])
    critic_params = list(sac.critic.parameters())
    frozen = [p.detach().clone() for p in critic_params]
    # the actor's loss sees the critics as constants
    q_pi = torch.func.functional_call(sac.critic, dict(zip([k for k, _ in sac.critic.named_parameters()], frozen,
                                                             strict=True)), (obs, a)).min(0).values
    actor_loss = (alpha * logp - q_pi).mean() + cfg.bc_weight * (a - act).pow(2).sum(-1).mean()
    alpha_loss = -(sac.log_alpha * (logp.detach() + cfg.target_entropy)).mean()
    params = [*critic_params, *sac.actor.parameters(), sac.log_alpha]
    loss = q_loss + actor_loss + alpha_loss if train_actor else q_loss
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    return [None if not train_actor and i >= len(critic_params) else g for i, g in enumerate(grads)]


@pytest.mark.parametrize(("bc_weight", "train_actor"), [(0.0, True), (0.5, True), (0.0, False)])
def test_hand_written_gradients_equal_autograd(bc_weight: float, train_actor: bool) -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=32, bc_weight=bc_weight))
    with torch.no_grad():  # targets apart from the critics, as after some updates
        for p in sac.target.parameters():
            p.add_(0.05 * torch.randn_like(p))
    batch, noise = fixed_batch(), torch.randn(512, 2)
    expected = autograd_reference(sac, batch, noise, train_actor)
    _, grads = sac.gradients(*batch, train_actor=train_actor, noise=noise)
    assert len(grads) == len(expected) == len(list(sac.optimizer.param_groups[0]["params"])) + 8 + 1
    for g, e in zip(grads, expected, strict=True):
        if e is None:
            assert g is None
        else:
            assert g is not None and g.shape == e.shape and g.dtype == torch.float32
            torch.testing.assert_close(g, e, rtol=1e-4, atol=1e-6)


def test_update_flops_counts_every_matmul_of_an_update(monkeypatch: pytest.MonkeyPatch) -> None:
    # oneDNN's fused linears are invisible to the counter; their addmm fallback is counted
    monkeypatch.setattr(sac_module, "_FUSED_LINEAR", False)
    sac = SAC(OBS, SACConfig(hidden=32, batch_size=64))
    batch = fixed_batch(64)
    sac.update(*batch)
    with FlopCounterMode(display=False) as counter:
        sac.update(*batch)
    assert counter.get_total_flops() == sac.update_flops() > 0


@pytest.mark.skipif(not BF16_NATIVE, reason="this CPU has no native bf16 matmuls: SACConfig.bf16 runs in fp32")
def test_bf16_gradients_are_close_to_fp32() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=64))
    low = SAC(OBS, SACConfig(hidden=64, bf16=True))
    low.load_state_dict(sac.state_dict())
    batch, noise = fixed_batch(), torch.randn(512, 2)
    _, exact = sac.gradients(*batch, noise=noise)
    _, approx = low.gradients(*batch, noise=noise)
    for g, e in zip(approx, exact, strict=True):
        assert g is not None and e is not None
        assert float((g - e).norm()) <= 0.1 * float(e.norm()) + 1e-6


def test_adam_step_equals_the_optimizer_step() -> None:
    torch.manual_seed(0)
    fast = SAC(OBS, SACConfig(hidden=16))
    slow = SAC(OBS, SACConfig(hidden=16))
    slow.load_state_dict(fast.state_dict())
    batch = fixed_batch()
    for step in range(3):
        torch.manual_seed(step)
        fast.update(*batch)  # the first step goes through optimizer.step() (it creates the state)
        torch.manual_seed(step)
        _, grads = slow.gradients(*batch)
        for p, g in zip(slow._params, grads, strict=True):
            p.grad = g
        slow.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(slow._targets, slow._online, slow.config.tau)
    for a, b in zip(fast.parameters(), slow.parameters(), strict=True):
        assert torch.equal(a, b)
    # critics alone: the actor and the temperature do not move, their Adam steps do not advance
    actor = [p.clone() for p in fast.actor.parameters()]
    steps = float(fast.optimizer.state[fast.log_alpha]["step"])
    fast.update(*batch, train_actor=False)
    assert all(torch.equal(a, b) for a, b in zip(actor, fast.actor.parameters(), strict=True))
    assert float(fast.optimizer.state[fast.log_alpha]["step"]) == steps
