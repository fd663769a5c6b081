"""`fleet eval` and `fleet learner ...`.

fleet eval [--policy P ...] [--episodes N] [--seed S] [--json] [--plot PNG]
    P: unicycle | ours | depthrays | a .onnx file; no --policy: the shipped pretrained policy
    (ours); --policy all: unicycle, depthrays and ours side by side. Episodes on the eval split
    of sim.envspec (seeds S .. S+N-1 of it), never seen in training.
fleet learner pretrain --seed S --steps N --out DIR [--obs rays] [--bf16]
fleet learner ship --checkpoint RUN/best.pt --out DIR   ONNX + sac.pt + meta.json with eval figures
fleet learner offline --data DATA --out DIR [--updates N]  learn from a site's logged episodes, no bus
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PRETRAINED = Path(__file__).parent / "pretrained"
SHIPPED = {"ours": PRETRAINED / "policy.onnx", "depthrays": PRETRAINED / "depthrays" / "policy.onnx"}


def _eval(args: argparse.Namespace) -> int:
    from services.learner import evaluate as E
    from services.learner.export import OnnxPolicy
    from services.learner.unicycle_policy import UnicyclePolicy
    from sim.envspec import split_seeds

    names = args.policy or ["ours"]
    if names == ["all"]:
        names = ["unicycle", "depthrays", "ours"]
    seeds = split_seeds("eval", args.episodes, first=args.seed)
    results: dict[str, dict[str, float]] = {}
    for name in names:
        policy = UnicyclePolicy() if name == "unicycle" else OnnxPolicy(SHIPPED.get(name, Path(name)))
        results[name] = E.evaluate(policy, policy.spec, seeds)
    if args.plot:
        E.plot(results, args.plot)
    if args.json:
        print(json.dumps(results[names[0]] if len(names) == 1 else results))
    else:
        print(f"{args.episodes} eval-split worlds, seeds {seeds[0]}..{seeds[-1]}")
        print(E.table(results))
        if args.plot:
            print(f"plot: {args.plot}")
    return 0


def _pretrain(args: argparse.Namespace) -> int:
    from services.learner import pretrain

    summary = pretrain.train(pretrain.config_of(args), args.out, progress=not args.no_progress)
    print(json.dumps(summary))
    return 0


def _ship(args: argparse.Namespace) -> int:
    from services.learner import export

    print(json.dumps(export.ship(args.checkpoint, args.out, args.name, args.episodes)))
    return 0


def _offline(args: argparse.Namespace) -> int:
    from services.learner import offline

    print(json.dumps(offline.train(args.data.resolve(), args.out, args.updates, args.seed,
                                   progress=not args.no_progress)))
    return 0


def add_pretrain_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of pretraining; unset ones keep services.learner.pretrain.PretrainConfig's defaults
    (kept here, torch-free, so that `fleet` starts fast)."""
    p.add_argument("--seed", type=int)
    p.add_argument("--steps", type=int, help="env steps in all, all envs together")
    p.add_argument("--out", type=Path, required=True, help="run folder: checkpoints, progress.jsonl")
    p.add_argument("--obs", choices=("boundary", "rays"), help="boundary: ours (default); rays: DepthRays")
    p.add_argument("--num-envs", type=int)
    p.add_argument("--threads", type=int, help="torch threads")
    p.add_argument("--bf16", action="store_true", help="bf16 matmuls (CPU AMX)")
    p.add_argument("--gaps", choices=("none", "randomized"),
                   help="randomized: actuation/tracking/sensor gaps drawn per episode (pretrain.TRAINING_GAPS)")
    p.add_argument("--init", help="start from this checkpoint's networks (another run's best.pt)")
    p.add_argument("--policy-lr", type=float, help="actor learning rate (SACConfig.policy_lr)")
    p.add_argument("--q-lr", type=float, help="critic learning rate (SACConfig.q_lr)")
    p.add_argument("--anneal", action="store_true", help="learning rates linearly down to 0 at the last step")
    p.add_argument("--learning-starts", type=int, help="env steps collected before the first update")
    p.add_argument("--eval-every", type=int, help="env steps between validations")
    p.add_argument("--eval-episodes", type=int, help="validation worlds per validation")
    p.add_argument("--no-progress", action="store_true")
    return p


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("eval", help="evaluate navigation policies on unseen simulated worlds")
    p.add_argument("--policy", action="append",
                   help="unicycle | ours | depthrays | all | PATH.onnx (repeatable; default: the shipped policy)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0, help="first seed of the eval split (offset)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", type=Path, help="write a PNG bar chart of the metrics")
    p.set_defaults(func=_eval)

    learner = subparsers.add_parser("learner", help="the SAC learner: pretraining, shipping a policy")
    sub = learner.add_subparsers(dest="learner_command", required=True)
    pt = add_pretrain_arguments(sub.add_parser("pretrain", help="pretrain in ProceduralSim (resumes from DIR)"))
    pt.set_defaults(func=_pretrain)
    sh = sub.add_parser("ship", help="export a checkpoint to ONNX, evaluate it, write meta.json")
    sh.add_argument("--checkpoint", type=Path, required=True)
    sh.add_argument("--out", type=Path, required=True)
    sh.add_argument("--name", default="ours")
    sh.add_argument("--episodes", type=int, default=100)
    sh.set_defaults(func=_ship)
    off = sub.add_parser("offline", help="learn from a site's logged episodes (gateway journal and recordings)")
    off.add_argument("--data", type=Path, required=True, help="the site's data folder")
    off.add_argument("--out", type=Path, required=True)
    off.add_argument("--updates", type=int, default=5000)
    off.add_argument("--seed", type=int, default=0)
    off.add_argument("--no-progress", action="store_true")
    off.set_defaults(func=_offline)
