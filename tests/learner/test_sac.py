import torch

from services.learner.sac import SAC, SACConfig

OBS = 12


def fixed_batch(n: int = 256) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(n, OBS, generator=g)
    act = torch.rand(n, 2, generator=g) * 2 - 1
    rew = torch.randn(n, generator=g)
    return obs, act, rew, torch.randn(n, OBS, generator=g), (torch.rand(n, generator=g) < 0.1).float()


def critic_loss(sac: SAC, batch: tuple[torch.Tensor, ...]) -> float:
    """The critic loss of `update`, with the same noise for every call."""
    obs, act, rew, next_obs, done = batch
    torch.manual_seed(1)
    with torch.no_grad():
        next_a, next_logp = sac.actor.sample(next_obs)
        alpha = sac.log_alpha.exp()
        target = rew + sac.config.gamma * (1 - done) * (sac.target(next_obs, next_a).min(0).values - alpha * next_logp)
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


def test_bf16_update_keeps_fp32_weights_and_learns() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=64, bf16=True))
    batch = fixed_batch()
    before = critic_loss(sac, batch)
    for _ in range(5):
        sac.update(*batch)
    assert all(p.dtype == torch.float32 for p in sac.parameters())
    assert critic_loss(sac, batch) < before


def test_checkpoint_round_trip() -> None:
    torch.manual_seed(0)
    sac = SAC(OBS, SACConfig(hidden=16))
    sac.update(*fixed_batch())
    again = SAC.from_checkpoint(sac.checkpoint())
    obs = torch.randn(4, OBS)
    torch.testing.assert_close(again.actor.deterministic(obs), sac.actor.deterministic(obs))
    assert again.optimizer.state_dict()["state"].keys() == sac.optimizer.state_dict()["state"].keys()
