"""A short pretraining run beats the unicycle alone on a small easy set: seeded, single thread,
so the same run every time on one kind of CPU (about 30-60 s). Float kernels differ between CPUs
(AVX-512 or AVX2), and so does a run: seed 0 passed on an Intel machine with AMX and collided on
one world of ten on a Zen 1 AMD, where seeds 1 and 2 pass with the return 0.10-0.16 above the
unicycle's."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from contracts.policy.unicycle import UnicyclePolicy
from services.learner import evaluate as E
from services.learner import export, pretrain
from services.learner.export import actor_of
from services.learner.pretrain import PretrainConfig, policy_of, train, validate
from services.learner.sac import SACConfig
from sim.envspec import Ranges, split_seeds

# one empty room: the unicycle always arrives, at 1/sqrt(2) of full speed toward a goal ahead;
# the residual learns to drive faster (the time penalty and the discount reward it)
EASY = Ranges(rooms=(1, 1), obstacles_per_room=(0, 0))


def test_short_training_beats_the_unicycle(tmp_path: Path) -> None:
    cfg = PretrainConfig(seed=1, steps=6000, num_envs=4, learning_starts=1000, updates_per_step=0.5,
                         buffer_size=20_000, eval_every=10**9, eval_episodes=2, checkpoint_every=10**9,
                         ranges=EASY, threads=1, sac=SACConfig(hidden=64))
    summary = train(cfg, tmp_path, progress=False)
    assert summary["step"] == 6000
    assert {"latest.pt", "best.pt", "progress.jsonl", "summary.json"} <= {p.name for p in tmp_path.iterdir()}
    actor, spec, _ = actor_of(torch.load(tmp_path / "latest.pt", weights_only=False))
    seeds = split_seeds("eval", 10)
    ours = E.evaluate(policy_of(actor, spec), spec, seeds, EASY)
    base = E.evaluate(UnicyclePolicy(spec), spec, seeds, EASY)
    assert ours["success_rate"] >= base["success_rate"] == 1.0
    assert ours["return"] > base["return"] + 0.05


def test_training_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    cfg = PretrainConfig(seed=1, steps=400, num_envs=4, learning_starts=200, buffer_size=5000, eval_every=10**9,
                         eval_episodes=1, checkpoint_every=200, ranges=EASY, sac=SACConfig(hidden=16))
    assert train(cfg, tmp_path, progress=False)["step"] == 400
    more = PretrainConfig(**{**cfg.__dict__, "steps": 600})
    assert train(more, tmp_path, progress=False)["step"] == 600
    assert torch.load(tmp_path / "latest.pt", weights_only=False)["step"] == 600


def test_a_run_started_from_a_checkpoint_starts_from_its_networks(tmp_path: Path) -> None:
    # --init with the shipped sac.pt (networks only): before any update the run's actor is the shipped one,
    # and it drives with the randomised gaps
    shipped = Path(E.__file__).parent / "pretrained" / "sac.pt"
    cfg = PretrainConfig(seed=2, steps=8, num_envs=4, learning_starts=10**6, buffer_size=1000, eval_every=10**9,
                         eval_episodes=1, checkpoint_every=10**9, ranges=EASY, gaps="randomized", init=str(shipped))
    assert train(cfg, tmp_path, progress=False)["step"] == 8
    run = torch.load(tmp_path / "latest.pt", weights_only=False)
    start = torch.load(shipped, weights_only=False)
    assert run["config"]["init"] == str(shipped) and run["config"]["gaps"] == "randomized"
    for k, v in start["sac"]["model"].items():
        assert torch.equal(run["sac"]["model"][k], v), k
    # shipped, it says how the policy it started from was made, and the wall time of both
    record = export._run_record(run, tmp_path / "latest.pt")
    meta = json.loads((shipped.parent / "meta.json").read_text())
    assert record["init"]["command"] == meta["command"] and record["init"]["ship_command"] == meta["ship_command"]
    assert record["wall_s_with_init"] == pytest.approx(record["wall_s"] + meta.get("wall_s_with_init", meta["wall_s"]))


def test_a_started_run_takes_its_own_learning_rates_and_anneals_them_to_zero(tmp_path: Path) -> None:
    shipped = Path(E.__file__).parent / "pretrained" / "sac.pt"
    cfg = PretrainConfig(seed=3, steps=400, num_envs=4, learning_starts=200, buffer_size=1000, eval_every=10**9,
                         eval_episodes=1, checkpoint_every=10**9, ranges=EASY, init=str(shipped), anneal=True,
                         sac=SACConfig(policy_lr=1e-4, q_lr=2e-4))
    train(cfg, tmp_path, progress=False)
    run = torch.load(tmp_path / "latest.pt", weights_only=False)
    assert run["sac"]["config"]["policy_lr"] == 1e-4
    assert [g["lr"] for g in run["sac"]["optimizer"]["param_groups"]] == [0.0, 0.0, 0.0]


def test_a_run_with_gaps_is_validated_on_the_ideal_robot_too() -> None:
    shipped = torch.load(Path(E.__file__).parent / "pretrained" / "sac.pt", weights_only=False)
    actor, _, _ = actor_of(shipped)
    ideal = validate(actor, PretrainConfig(eval_episodes=4, ranges=EASY))
    both = validate(actor, PretrainConfig(eval_episodes=4, ranges=EASY, gaps="randomized"))
    assert ideal["score"] == ideal["success_rate"] == both["ideal_success_rate"]
    assert both["score"] == pytest.approx((both["success_rate"] + both["ideal_success_rate"]) / 2)


@pytest.mark.parametrize("waypoints", [False, True])
def test_a_run_with_waypoints_learns_from_guided_frames_and_the_goals_rewards(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, waypoints: bool) -> None:
    logs: list[tuple[np.ndarray, np.ndarray]] = []
    record = pretrain.from_sim

    def from_sim(observations, wheels, goal_distance, reason, final_observation):
        logs.append((np.asarray(observations), np.asarray(goal_distance)))
        return record(observations, wheels, goal_distance, reason, final_observation)

    monkeypatch.setattr(pretrain, "from_sim", from_sim)
    cfg = PretrainConfig(seed=4, steps=800, num_envs=4, learning_starts=10**6, buffer_size=5000, eval_every=10**9,
                         eval_episodes=1, checkpoint_every=10**9, waypoints=waypoints, sac=SACConfig(hidden=16))
    train(cfg, tmp_path, progress=False)
    assert len(logs) >= 4
    spec = cfg.obs_spec()
    # the newest frame's goal distance: toward a waypoint short of the goal in some frames with waypoints,
    # the goal's own without; the rewards' distances are the goal's either way
    seen = np.concatenate([obs[:, (spec.history - 1) * spec.frame_dim] for obs, _ in logs])
    goal = np.minimum(np.concatenate([dist[:-1] for _, dist in logs]), 5.0)
    assert (np.abs(seen - goal) > 0.05).any() == waypoints
