"""Pretraining's command-line arguments, torch-free so that `fleet` starts fast: `fleet learner pretrain`
and `python -m services.learner.pretrain` both take them."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_pretrain_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of pretraining; unset ones keep services.learner.pretrain.PretrainConfig's defaults
    (kept here, torch-free, so that `fleet` starts fast)."""
    p.add_argument("--seed", type=int, help="torch's, numpy's and the worlds' seed (default 0)")
    p.add_argument("--steps", type=int, help="env steps in all, all envs together")
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints, progress.jsonl")
    p.add_argument("--obs", choices=("boundary", "rays"), help="boundary: ours (default); rays: DepthRays")
    p.add_argument("--num-envs", type=int, help="simulated envs stepped together (default 8)")
    p.add_argument("--threads", type=int, help="torch threads")
    p.add_argument("--bf16", action="store_true", help="bf16 matmuls (CPU AMX)")
    p.add_argument("--gaps", choices=("none", "randomized"),
                   help="randomized: actuation/tracking/sensor gaps drawn per episode (pretrain.TRAINING_GAPS)")
    p.add_argument("--init", help="start from this checkpoint's networks (another run's best.pt)")
    p.add_argument("--policy-lr", type=float, help="actor learning rate (SACConfig.policy_lr)")
    p.add_argument("--q-lr", type=float, help="critic learning rate (SACConfig.q_lr)")
    p.add_argument("--anneal", action="store_true", help="learning rates linearly down to 0 at the last step")
    p.add_argument("--waypoints", type=float, nargs="?", const=1.0, metavar="SHARE",
                   help="drive (and validate) toward the waypoints of each robot's own map (a boundary policy "
                        "only); the policy is then trained so, and every driver runs it so (its metadata's "
                        "obs_toward); with SHARE, that share of the episodes, the rest straight at the goal "
                        "(validated both ways; the policy drives straight unless told)")
    p.add_argument("--n-step", type=int, help="rewards summed per transition before bootstrapping (SACConfig.n_step)")
    p.add_argument("--reverse-to-turn", action="store_true",
                   help="drive with the command that turns where it would reverse (SACConfig.reverse_to_turn)")
    p.add_argument("--learning-starts", type=int, help="env steps collected before the first update")
    p.add_argument("--detour-fraction", type=float,
                   help="share of training episodes whose way to the goal is a detour (a curriculum; "
                        "default: the worlds' own, about a quarter)")
    p.add_argument("--eval-every", type=int, help="env steps between validations")
    p.add_argument("--eval-episodes", type=int, help="validation worlds per validation")
    p.add_argument("--no-progress", action="store_true", help="no progress bar over the steps on stderr")
    return p
