"""Pretraining in ProceduralSim: SAC over vectorised simulated envs, with checkpoints.

    python -m services.learner.pretrain --seed 0 --steps 600000 --out runs/ours
    python -m services.learner.pretrain --obs rays --seed 0 --steps 600000 --out runs/depthrays
    python -m services.learner.pretrain --init runs/ours/best.pt --gaps randomized --steps 150000 --out runs/ours-dr

Each env step the policy's wheel commands (unicycle + residual, as on a robot) drive
`num_envs` envs; a finished episode becomes an EpisodeLog and its transitions, as an uploaded
recording would (services.learner.transitions). Every `eval_every` steps the deterministic policy
drives validation worlds (train split, seeds never drawn in training in practice, never the
eval split) and the best one is kept. `--out` holds latest.pt (resumed from when present),
best.pt, every validated checkpoint in validated/, and progress.jsonl; training from a checkpoint
resumes its step count, the replay buffer refills first (it is not saved: 100s of MB).
`--init CHECKPOINT` starts a new run from another run's networks and optimiser (its buffer fills
with the new run's episodes first); `--gaps randomized` drives (and validates) with the actuation,
tracking and sensor gaps of TRAINING_GAPS drawn per episode, so that the policy does not rely on
an ideal robot. `--waypoints` trains (and validates) the policy toward waypoints: its goal
features point at the waypoints its robot's own map gives (contracts.policy.waypoints), the
rewards stay the goal's, and its checkpoints and exports say so (ObsSpec.toward), so that every
driver runs it so; `--waypoints 0.5` so half of the episodes (drawn per episode), the rest straight
at the goal, and validates both ways (such a policy drives straight unless told).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from bus.progress import bar as progress_bar
from contracts.policy import unicycle as unicycle_policy
from contracts.policy.observations import History, ObsSpec
from contracts.policy.waypoints import WaypointConfig, Waypoints
from services.learner import evaluate as E
from services.learner.arguments import add_pretrain_arguments
from services.learner.replay import ReplayBuffer
from services.learner.sac import SAC, SACConfig
from services.learner.transitions import from_sim, transitions
from sim.env import ProceduralSimEnv
from sim.envspec import Ranges, split_seeds
from sim.gaps import Gaps
from sim.vec import VecProceduralSim

#: Validation worlds: the end of the train split, kept apart from the eval split (only for
#: choosing the best checkpoint).
VALIDATION_FIRST = 999_000_000

#: Domain randomisation of `--gaps randomized`: each episode draws wheel gains in 0.75-1.25 of nominal
#: per wheel and an actuation delay of 0-0.2 s, with a dead band and the phone's tracking and sensor
#: noise. A robot off the production line is somewhere in there (contracts.policy.worlds.FIELD_GAPS, the
#: simulated fleet's, is one such point); a policy trained on the ideal robot alone loses a third
#: of its successes there.
TRAINING_GAPS = Gaps(wheel_gain_spread=0.25, dead_band=0.03, delay_s=0.1, delay_spread_s=0.1,
                     pose_noise=(0.01, 0.01), pose_drift=(0.01, 0.005), tracking_loss_rate=0.02,
                     depth_ray_noise=0.01, boundary_noise=1.0)
GAPS = {"none": Gaps(), "randomized": TRAINING_GAPS}


@dataclass
class PretrainConfig:
    seed: int = 0
    steps: int = 600_000  # env steps, all envs together
    obs: str = "boundary"  # boundary (ours) | rays (DepthRays)
    num_envs: int = 8
    learning_starts: int = 10_000
    updates_per_step: float = 0.5  # gradient updates per env step
    buffer_size: int = 300_000
    eval_every: int = 25_000
    # validation worlds per check: ~0.05 s each; at 50, two checks of one policy differ by 10-20 points
    eval_episodes: int = 200
    checkpoint_every: int = 10_000
    episodes_per_world: int = 4  # a world build costs ~4 ms; its extra episodes ~0.1 ms each
    detour_fraction: float = 0.0  # the share of training episodes that are detours (SimConfig.detour_fraction)
    ranges: Ranges = field(default_factory=lambda: E.EVAL_RANGES)
    threads: int = 1
    gaps: str = "none"  # a key of GAPS
    init: str | None = None  # a checkpoint (best.pt, latest.pt) to start from
    # the share of episodes whose goal features point at the map's waypoints (contracts.policy.waypoints):
    # 0 none, 1 all; a policy trained on all of them no longer avoids what lies between it and the goal
    waypoints: float = 0.0
    # learning rates linearly down to 0 at the last step: SAC's policy swings by 10-20 points of
    # validation success between checks at constant rates; a run that anneals ends where it settled
    anneal: bool = False
    sac: SACConfig = field(default_factory=SACConfig)

    @classmethod
    def from_saved(cls, config: dict) -> PretrainConfig:
        """The config of a checkpoint (its `asdict` form; ranges at their default)."""
        saved = dict(config)
        sac = SACConfig(**saved.pop("sac"))
        return cls(**{k: v for k, v in saved.items() if k != "ranges"}, sac=sac)

    def obs_spec(self) -> ObsSpec:
        """What the policy sees: toward the waypoints where it trained on them alone (its contract:
        ObsSpec.guided), else toward the goal (a share trains it for both, and validates both)."""
        if self.obs == "rays":
            return ObsSpec("rays", 11)
        return ObsSpec("boundary", 32, toward="waypoints" if self.waypoints >= 1 else "goal")


def policy_of(actor: torch.nn.Module, spec: ObsSpec, reverse_to_turn: bool = False) -> E.Policy:
    """The deterministic policy as the robot runs it: unicycle_policy.command, clip(unicycle + residual)."""

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            res = actor.deterministic(torch.from_numpy(obs)).numpy()
        return unicycle_policy.command(obs[:, spec.angle_index], res, reverse_to_turn)

    return act


def validate(actor: torch.nn.Module, cfg: PretrainConfig) -> dict[str, float]:
    """The deterministic policy on the validation worlds, with the run's gaps; a run with gaps is
    validated on the ideal robot as well (`ideal_*`: the evaluation's robot). `score`, which picks
    best.pt, is the success rate, or the mean of both where there are two."""
    spec = cfg.obs_spec()
    seeds = split_seeds("train", cfg.eval_episodes, first=VALIDATION_FIRST)
    policy = policy_of(actor, spec, cfg.sac.reverse_to_turn)
    # each way the run drives: straight at the goal, toward waypoints, or both (the guided ones "waypoints_")
    guided = WaypointConfig()
    ways: dict[str, WaypointConfig | None] = (
        {"": None} if cfg.waypoints == 0 else {"": guided} if cfg.waypoints >= 1 else {"": None, "waypoints_": guided})
    robots = {"": GAPS[cfg.gaps]} if cfg.gaps == "none" else {"": GAPS[cfg.gaps], "ideal_": GAPS["none"]}
    out: dict[str, float] = {}
    successes = []
    for robot, gaps in robots.items():
        for way, waypoints in ways.items():
            val = E.evaluate(policy, spec, seeds, cfg.ranges, gaps=gaps, waypoints=waypoints)
            out.update({f"{robot}{way}{k}": v for k, v in val.items() if not (robot or way) or k != "episodes"})
            successes.append(val["success_rate"])
    return {**out, "score": sum(successes) / len(successes)}


def train(cfg: PretrainConfig, out: Path, progress: bool = True) -> dict:
    """Train (or resume) into `out`; returns the summary also written to out/summary.json."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    spec = cfg.obs_spec()
    out.mkdir(parents=True, exist_ok=True)
    latest = out / "latest.pt"
    step, best, wall0 = 0, -1.0, 0.0
    if latest.exists():
        ckpt = torch.load(latest, weights_only=False)
        sac = SAC.from_checkpoint(ckpt["sac"])
        step, best, wall0 = ckpt["step"], ckpt["best"], ckpt["wall_s"]
        # a resumed run continues with fresh streams; seeded, but not the same as an unbroken run
        torch.manual_seed(cfg.seed + step)
        rng = np.random.default_rng(cfg.seed + step)
    elif cfg.init is not None:
        # the networks and optimiser state of the start, this run's SAC config (learning rates)
        sac = SAC.from_checkpoint(torch.load(cfg.init, weights_only=False)["sac"], cfg.sac)
    else:
        sac = SAC(spec.dim, cfg.sac)
    buffer = ReplayBuffer(cfg.buffer_size, spec.dim, seed=cfg.seed + step)
    n = cfg.num_envs
    gaps = GAPS[cfg.gaps]
    envs = VecProceduralSim(
        n, E.sim_config(spec, cfg.ranges, split="train", episodes_per_world=cfg.episodes_per_world, gaps=gaps,
                      detour_fraction=cfg.detour_fraction)
    )
    obs_dict, _ = envs.reset(seed=int(rng.integers(2**31)))

    def guide(env: ProceduralSimEnv) -> Waypoints | None:
        """The waypoints of the episode just begun in `env`, or None where it drives straight at the goal."""
        share = cfg.waypoints  # drawn only for a share in (0, 1): runs of 0 or 1 draw what they drew before
        return E.guide_of(env, WaypointConfig()) if share >= 1 or rng.random() < share else None

    guides = [guide(env) for env in envs.envs] if cfg.waypoints else []
    history = History(spec, n)
    obs = history.reset(spec.sim_frame(_guided(obs_dict, envs, guides)))
    ep_obs: list[list[np.ndarray]] = [[] for _ in range(n)]
    ep_wheels: list[list[np.ndarray]] = [[] for _ in range(n)]
    ep_dist: list[list[float]] = [[float(d)] for d in obs_dict["goal"][:, 0]]
    recent: list[str] = []  # stop reasons of the last episodes, for the progress bar
    log = (out / "progress.jsonl").open("a")
    start = time.monotonic()
    updates_owed, losses = 0.0, {}
    fresh = step  # steps collected since (re)start: updates wait for learning_starts of them
    bar = progress_bar(total=cfg.steps, initial=step, disable=not progress, unit="step", dynamic_ncols=True)
    scale, returns = cfg.sac.residual_scale, cfg.sac.returns()
    while step < cfg.steps:
        if len(buffer) < cfg.learning_starts and fresh == 0 and cfg.init is None:
            # a fresh actor's residuals are all but uniform anyway; a started one (--init) collects its own
            residual = rng.uniform(-scale, scale, (n, 2)).astype(np.float32)
        else:
            with torch.inference_mode():
                residual = sac.actor.sample(torch.from_numpy(obs))[0].numpy()
        wheels = unicycle_policy.command(obs[:, spec.angle_index], residual, cfg.sac.reverse_to_turn)
        for i, g in enumerate(guides):
            if g is not None:
                wheels[i] = g.wheels(wheels[i])
        obs_dict, _, term, trunc, infos = envs.step(wheels)
        dist = obs_dict["goal"][:, 0].astype(np.float64)  # the goal's: rewards are the goal's
        done = term | trunc
        finals = {}
        for i, last in infos.get("final_obs", {}).items():
            dist[i] = float(last["goal"][0])
            if guides:  # the ended episode's last frame through its own map, then the next episode's
                ended = guides[i]
                if ended is not None:
                    pose, tracking = infos["final_pose"][i]
                    last = {**last, "goal": ended.goal_features(pose, last["boundary"], tracking)}
                guides[i] = guide(envs.envs[i])
            finals[i] = spec.sim_frame(last)
        first = spec.sim_frame(_guided(obs_dict, envs, guides))  # a new episode's first frame where one ended
        frames = first.copy()
        for i, last in finals.items():
            frames[i] = last
        next_obs = history.push(frames)
        for i in range(n):
            ep_obs[i].append(obs[i])
            ep_wheels[i].append(wheels[i])
            ep_dist[i].append(float(dist[i]))
            if done[i]:
                reason = infos["reason"][i]
                episode = from_sim(ep_obs[i], ep_wheels[i], ep_dist[i], reason, next_obs[i])
                buffer.add(transitions(episode, spec, returns))
                recent = [*recent[-99:], reason]
                ep_obs[i], ep_wheels[i], ep_dist[i] = [], [], [float(obs_dict["goal"][i, 0])]
        obs = history.reset(first, which=done) if done.any() else next_obs
        step += n
        if fresh < cfg.learning_starts:
            fresh += n
        if len(buffer) >= min(cfg.learning_starts, cfg.buffer_size) and fresh >= cfg.learning_starts:
            updates_owed += n * cfg.updates_per_step
            if cfg.anneal:
                sac.scale_learning_rates(max(0.0, 1.0 - step / cfg.steps))
            while updates_owed >= 1:
                losses = sac.update(*buffer.sample(cfg.sac.batch_size))
                updates_owed -= 1
        bar.update(n)
        if recent and step % (n * 50) == 0:
            bar.set_postfix(success=f"{recent.count('goal') / len(recent):.2f}",
                            collision=f"{recent.count('collision') / len(recent):.2f}",
                            alpha=f"{float(losses['alpha']) if losses else 0:.3f}", refresh=False)
        if step % cfg.eval_every < n or step >= cfg.steps:
            val = validate(sac.actor, cfg)
            wall = wall0 + time.monotonic() - start
            row = {"step": step, "wall_s": round(wall, 1), **val,
                   **{k: float(v) for k, v in losses.items()},
                   "train_success": recent.count("goal") / max(1, len(recent))}
            log.write(json.dumps(row) + "\n")
            log.flush()
            tqdm.write(json.dumps(row))
            validated = {"sac": sac.checkpoint(), "step": step, "validation": val, "obs": asdict(spec),
                         "wall_s": wall, "config": asdict(cfg)}
            # every validated checkpoint is kept: the validation worlds pick best.pt, so a fair
            # choice among them needs other worlds (fleet eval --compare)
            (out / "validated").mkdir(exist_ok=True)
            kept = out / "validated" / f"step-{step:07d}.pt"
            _replace(kept, partial(torch.save, validated))
            if val["score"] > best:
                best = val["score"]
                _replace(out / "best.pt", partial(shutil.copyfile, kept))
        if step % cfg.checkpoint_every < n or step >= cfg.steps:
            state = {"sac": sac.checkpoint(), "step": step, "best": best,
                     "wall_s": wall0 + time.monotonic() - start, "config": asdict(cfg)}
            _replace(latest, partial(torch.save, state))
    bar.close()
    envs.close()
    summary = {"step": step, "best_validation_success": best, "wall_s": round(wall0 + time.monotonic() - start, 1)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _guided(obs_dict: dict[str, np.ndarray], envs: VecProceduralSim,
            guides: list[Waypoints | None]) -> dict[str, np.ndarray]:
    """The batch with each guided env's goal features toward its waypoints (the rest unchanged)."""
    if not guides:
        return obs_dict
    goal = obs_dict["goal"].copy()
    for i, (env, guide) in enumerate(zip(envs.envs, guides, strict=True)):
        if guide is not None:
            goal[i] = guide.goal_features(env.pose_estimate, obs_dict["boundary"][i], env.tracking)
    return {**obs_dict, "goal": goal}


def _replace(path: Path, write: Callable[[Path], object]) -> None:
    """`write` a temporary file, then rename it to `path`: a run killed while saving keeps the previous file."""
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)


def config_of(args: argparse.Namespace) -> PretrainConfig:
    """The config of `fleet learner pretrain` / `python -m services.learner.pretrain` arguments
    (services.learner.arguments.add_pretrain_arguments; unset ones keep the dataclass defaults)."""
    if args.init is not None and not Path(args.init).is_file():
        raise SystemExit(f"pretrain: --init {args.init}: no such checkpoint; give another run's best.pt or latest.pt")
    if args.waypoints is not None and not 0.0 <= args.waypoints <= 1.0:
        raise SystemExit(f"pretrain: --waypoints {args.waypoints}: give the share of episodes in [0, 1] "
                         "(--waypoints alone: all of them)")
    if args.waypoints and args.obs == "rays":
        raise SystemExit("pretrain: --waypoints maps the floor boundary, which a rays policy does not see; "
                         "drop --waypoints or train --obs boundary")
    given = {k: getattr(args, k) for k in ("seed", "steps", "obs", "num_envs", "threads", "gaps", "init",
                                           "eval_every", "eval_episodes", "learning_starts", "detour_fraction")}
    rates = {k: getattr(args, k) for k in ("policy_lr", "q_lr", "n_step") if getattr(args, k) is not None}
    return PretrainConfig(**{k: v for k, v in given.items() if v is not None}, anneal=args.anneal,
                          waypoints=args.waypoints or 0.0,
                          sac=SACConfig(bf16=args.bf16, reverse_to_turn=args.reverse_to_turn, **rates))


def command_of(cfg: PretrainConfig, out: str) -> str:
    """The command line that trains `cfg` into `out` (the inverse of config_of)."""
    flags = f"--seed {cfg.seed} --steps {cfg.steps} --obs {cfg.obs} --num-envs {cfg.num_envs} --threads {cfg.threads}"
    default, default_sac = PretrainConfig(), SACConfig()
    for name in ("gaps", "init", "learning_starts", "eval_every", "eval_episodes", "detour_fraction"):
        if getattr(cfg, name) != getattr(default, name):
            flags += f" --{name.replace('_', '-')} {getattr(cfg, name)}"
    for name in ("policy_lr", "q_lr"):
        if getattr(cfg.sac, name) != getattr(default_sac, name):
            flags += f" --{name.replace('_', '-')} {getattr(cfg.sac, name):g}"
    if cfg.sac.n_step != default_sac.n_step:
        flags += f" --n-step {cfg.sac.n_step}"
    flags += " --anneal" * cfg.anneal
    if cfg.waypoints:
        flags += " --waypoints" if cfg.waypoints >= 1 else f" --waypoints {cfg.waypoints:g}"
    flags += " --bf16" * cfg.sac.bf16 + " --reverse-to-turn" * cfg.sac.reverse_to_turn
    return f"python -m services.learner.pretrain {flags} --out {out}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.learner.pretrain", description=__doc__.splitlines()[0])
    args = add_pretrain_arguments(p).parse_args(argv)
    summary = train(config_of(args), args.out, progress=not args.no_progress)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
