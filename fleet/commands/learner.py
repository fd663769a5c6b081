"""`fleet eval` and `fleet learner ...`.

fleet eval [--policy P ...] [--episodes N] [--seed S] [--json] [--plot PNG]
    P: unicycle | ours | depthrays | a .onnx file | a pretraining checkpoint .pt; no --policy: the
    shipped pretrained policy (ours); --policy all: unicycle, depthrays and ours side by side.
    Episodes on the eval split of sim.envspec (seeds S .. S+N-1 of it), never seen in training.
    --compare: each policy against the first, paired, on the same worlds (sign test);
    --worlds selection: train-split worlds for picking a checkpoint, leaving the eval split unseen;
    --worlds fleet-heldout | fleet-test: the fleet's (the online learner's held-out worlds, the demo's test
    worlds), with the fleet's robots unless --robot ideal.
fleet learner pretrain --seed S --steps N --out DIR [--obs rays] [--bf16]
fleet learner ship --checkpoint RUN/best.pt --out DIR   ONNX + sac.pt + meta.json with eval figures
fleet learner offline [--data DATA] --out DIR [--updates N]  learn from a site's logged episodes, no bus
fleet learner motors [--data DATA] [--calibrate IN.onnx --out OUT.onnx]  the fleet's motors from its recordings
    DATA: the site's data folder, as every fleet command: $FLEET_DATA or ./fleet-data unless given.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bus.progress import bar as progress_bar
from fleet.commands.common import add_data_arg, existing_file, positive_int
from services.learner import SHIPPED
from services.learner.arguments import add_pretrain_arguments

#: `--worlds selection`: train-split worlds kept for choosing among checkpoints, past the
#: pretraining validation's (from 999,000,000): neither validated on nor the evaluation's.
SELECTION_FIRST = 999_001_000


def _policy(name: str):  # -> a policy with .spec
    from contracts.policy.unicycle import UnicyclePolicy  # lazy: torch and mujoco; `fleet` starts without them
    from services.learner.export import (  # lazy: torch and mujoco; `fleet` starts without them
        CheckpointPolicy,
        OnnxPolicy,
    )

    if name == "unicycle":
        return UnicyclePolicy()
    path = SHIPPED.get(name, Path(name))
    if not path.is_file():
        raise SystemExit(f"--policy {name}: no such policy; give unicycle, ours, depthrays, all, "
                         "an .onnx file or a pretraining checkpoint (.pt)")
    checkpoint = path.suffix == ".pt"
    try:
        return CheckpointPolicy(path) if checkpoint else OnnxPolicy(path)
    except Exception as e:  # a broken or foreign file: onnxruntime, torch and our metadata all raise their own
        what = "a pretraining checkpoint" if checkpoint else "an exported policy"
        first = str(e).splitlines()[0] if str(e) else repr(e)
        raise SystemExit(f"--policy {name}: cannot load it as {what} ({type(e).__name__}: {first}); "
                         "give a file that `fleet learner ship` or `fleet learner pretrain` wrote") from None


def _worlds(name: str, seed: int):  # -> (split, first seed, ranges, the robot they are meant for)
    from services.learner import evaluate as E  # lazy: torch and mujoco; `fleet` starts without them

    if name == "eval":
        return "eval", seed, E.EVAL_RANGES, "ideal"
    if name == "selection":
        return "train", SELECTION_FIRST + seed, E.EVAL_RANGES, "ideal"
    from contracts.policy.worlds import WorldPlan  # lazy: torch and mujoco; `fleet` starts without them
    from fleet.demo import TEST_FIRST  # lazy: torch and mujoco; `fleet` starts without them
    from services.learner.online import OnlineConfig  # lazy: torch and mujoco; `fleet` starts without them

    first = OnlineConfig().eval_first if name == "fleet-heldout" else TEST_FIRST
    return "eval", first + seed, WorldPlan().ranges, "field"


def _robot_gaps(robot: str):  # -> sim.gaps.Gaps
    from contracts.policy.worlds import FIELD_GAPS  # lazy: torch and mujoco; `fleet` starts without them
    from sim.gaps import Gaps  # lazy: torch and mujoco; `fleet` starts without them

    return FIELD_GAPS if robot == "field" else Gaps()


def _eval(args: argparse.Namespace) -> int:
    from contracts.policy.waypoints import WaypointConfig  # lazy: torch and mujoco; `fleet` starts without them
    from services.learner import evaluate as E  # lazy: torch and mujoco; `fleet` starts without them
    from sim.envspec import split_seeds  # lazy: torch and mujoco; `fleet` starts without them

    names = args.policy or ["ours"]
    if names == ["all"]:
        names = ["unicycle", "depthrays", "ours"]
    if args.compare and len(names) < 2:
        raise SystemExit("--compare needs two or more --policy; the first is the baseline")
    split, first, ranges, robot = _worlds(args.worlds, args.seed)
    robot = args.robot or robot
    gaps = _robot_gaps(robot)
    seeds = split_seeds(split, args.episodes, first=first)
    episodes: dict[str, list[dict[str, float]]] = {}
    traces: dict[str, list[E.Trace]] = {name: [] for name in names}
    guided: dict[str, bool] = {}  # as each was trained, or as --(no-)waypoints says for those that see the boundary
    policies = {name: _policy(name) for name in names}  # all loaded first: a bad --policy is said at once
    # one bar over every policy's episodes, on stderr; none under --json (a script reads the output)
    with progress_bar(total=len(names) * len(seeds), unit="ep", desc=Path(names[0]).name, disable=args.json) as bar:
        for name, policy in policies.items():
            bar.set_description(Path(name).name, refresh=False)  # shown at the episode's update
            guided[name] = policy.spec.guided_where_it_can(args.waypoints)
            episodes[name] = E.episodes(policy, policy.spec, seeds, ranges,
                                        traces=traces[name] if args.failures else None,
                                        waypoints=WaypointConfig() if guided[name] else None,
                                        on_episode=lambda _: bar.update(), gaps=gaps)
    results = {name: E.summary(eps) for name, eps in episodes.items()}
    if args.compare:
        base = [e["success"] for e in episodes[names[0]]]
        for name in names[1:]:
            results[name]["vs_first"] = E.paired([e["success"] for e in episodes[name]], base)
    if args.plot:
        E.plot(results, args.plot, f"{args.episodes} {args.worlds} worlds ({split} split, seeds {seeds[0]}.."
                                   f"{seeds[-1]}), {robot} robot")
    failures = {}
    if args.failures:
        one = len(names) == 1
        for name in names:
            out = args.failures if one else args.failures.with_name(f"{Path(name).stem}-{args.failures.name}")
            E.plot_failures(traces[name], out, name)
            failures[name] = out
    if args.json:
        # one policy: its metrics and what they were measured on; several: keyed by policy
        worlds = {"worlds": args.worlds, "robot": robot, "split": split, "first_seed": seeds[0]}
        one = {**results[names[0]], "policy": names[0], **worlds, "waypoints": guided[names[0]]}
        print(json.dumps(one if len(names) == 1 else {n: {**r, "waypoints": guided[n]} for n, r in results.items()}))
        return 0
    toward = ", toward the robot's own waypoints" if all(guided.values()) else ""
    print(f"{args.episodes} {args.worlds} worlds ({split} split, seeds {seeds[0]}..{seeds[-1]}), {robot} robot{toward}")
    if any(guided.values()) and not all(guided.values()):
        print("toward the robot's own waypoints: " + ", ".join(n for n, g in guided.items() if g)
              + "; straight at the goal: " + ", ".join(n for n, g in guided.items() if not g))
    print(E.table(results))
    if args.compare:
        for name in names[1:]:
            t = results[name]["vs_first"]
            print(f"{name} vs {names[0]}: wins {t['wins']}, losses {t['losses']} (worlds only one of them "
                  f"succeeds on); sign test p = {t['p_better']:.3f} that it is better")
    if args.plot:
        print(f"plot: {args.plot}")
    for name, out in failures.items():
        print(f"failures of {name}: {out}")
    return 0


def _pretrain(args: argparse.Namespace) -> int:
    from services.learner import pretrain  # lazy: torch and mujoco; `fleet` starts without them

    summary = pretrain.train(pretrain.config_of(args), args.out, progress=not args.no_progress)
    print(json.dumps(summary))
    return 0


def _ship(args: argparse.Namespace) -> int:
    from services.learner import export  # lazy: torch and mujoco; `fleet` starts without them

    print(json.dumps(export.ship(args.checkpoint, args.out, args.name, args.episodes, args.reverse_to_turn)))
    return 0


def _offline(args: argparse.Namespace) -> int:
    from services.learner import offline  # lazy: torch and mujoco; `fleet` starts without them

    print(json.dumps(offline.train(args.data.resolve(), args.out, args.updates, args.seed,
                                   progress=not args.no_progress)))
    return 0


def _motors(args: argparse.Namespace) -> int:
    from contracts.motors import MIN_EPISODES  # lazy: torch and mujoco; `fleet` starts without them
    from services.learner import calibration, offline  # lazy: torch and mujoco; `fleet` starts without them

    if (args.calibrate is None) != (args.out is None):
        raise SystemExit("--calibrate IN.onnx and --out OUT.onnx go together; give both, or neither")
    if args.calibrate is not None and not args.calibrate.is_file():  # said before the recordings are read
        raise SystemExit(f"--calibrate {args.calibrate}: no such file; give a control policy's .onnx")
    at_least = MIN_EPISODES if args.at_least is None else args.at_least
    m = offline.motors(args.data.resolve(), at_least)
    if args.calibrate is not None:
        if m["wheel_scale"] is None:
            raise SystemExit(f"{m['measured']} episodes measured the motors, fewer than --at-least "
                             f"{at_least}; nothing to calibrate with yet")
        try:
            model = calibration.calibrated(args.calibrate.read_bytes(), tuple(m["wheel_scale"]))
        except Exception as e:  # unreadable, not ONNX, or not a control policy's graph
            raise SystemExit(f"cannot calibrate {args.calibrate} ({e}); give a control policy's "
                             ".onnx, as `fleet learner ship` or `fleet policy` gives it") from None
        args.out.write_bytes(model)
        m["calibrated"] = str(args.out)
    if args.json:
        print(json.dumps(m))
        return 0
    fleet = "not enough to say" if m["ratio"] is None else (
        f"left/right {m['ratio']:.3f}, wheel scale ({m['wheel_scale'][0]:.3f}, {m['wheel_scale'][1]:.3f})")
    print(f"{m['episodes']} accepted episodes, {m['measured']} measured the motors: {fleet}")
    print(f"{'robot':<24} {'episodes':>8} {'measured':>8} {'left/right':>10} {'vs fleet':>9}")
    for robot, r in m["robots"].items():
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.3f}"
        off = "-" if r["off"] is None else f"{100 * r['off']:+.1f} %"
        check = "  check its motors: the fleet's wheel scale does not fit it" if r["check"] else ""
        print(f"{robot:<24} {r['episodes']:>8} {r['measured']:>8} {ratio:>10} {off:>9}{check}")
    if args.calibrate is not None:
        print(f"calibrated: {args.out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("eval", help="evaluate navigation policies on unseen simulated worlds")
    p.add_argument("--policy", action="append",
                   help="unicycle | ours | depthrays | all | PATH.onnx (repeatable; default: the shipped policy)")
    p.add_argument("--episodes", type=positive_int, default=100, help="worlds, one episode each (default 100)")
    p.add_argument("--seed", type=int, default=0, help="first seed of the worlds (an offset into --worlds)")
    p.add_argument("--worlds", choices=("eval", "selection", "fleet-heldout", "fleet-test"), default="eval",
                   help="eval: the evaluation's worlds (the default); selection: train-split worlds kept for "
                        "choosing among checkpoints; fleet-heldout / fleet-test: the fleet's distribution, the "
                        "online learner's held-out worlds / fleet demo's test worlds")
    p.add_argument("--robot", choices=("ideal", "field"),
                   help="ideal: no gaps; field: the fleet's robots (FIELD_GAPS). Default: what the worlds are for")
    p.add_argument("--compare", action="store_true",
                   help="paired: each policy against the first on the same worlds (wins, losses, sign test)")
    p.add_argument("--waypoints", action=argparse.BooleanOptionalAction,
                   help="drive toward waypoints from the robot's own map of what it saw (contracts.policy.waypoints), "
                        "or (--no-waypoints) straight at the goal; default: as each policy was trained (its "
                        "metadata's obs_toward; the unicycle and DepthRays straight)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON for scripts (no progress bar)")
    p.add_argument("--plot", type=Path, help="write a PNG bar chart of the metrics")
    p.add_argument("--failures", type=Path,
                   help="write a PNG of the episodes that failed, seen from above (with several policies, "
                        "one each: NAME-PNG)")
    p.set_defaults(func=_eval)

    learner = subparsers.add_parser("learner", help="the SAC learner: pretraining, shipping a policy")
    sub = learner.add_subparsers(dest="learner_command", required=True)
    pt = add_pretrain_arguments(sub.add_parser("pretrain", help="pretrain in ProceduralSim (resumes from DIR)"))
    pt.set_defaults(func=_pretrain)
    sh = sub.add_parser("ship", help="export a checkpoint to ONNX, evaluate it, write meta.json")
    sh.add_argument("--checkpoint", type=existing_file, required=True,
                    help="a pretraining run's checkpoint (RUN/best.pt), or a shipped sac.pt to ship again")
    sh.add_argument("--out", type=Path, required=True, help="the folder for policy.onnx, sac.pt and meta.json")
    sh.add_argument("--name", default="ours", help="the policy's name in its metadata (default %(default)s)")
    sh.add_argument("--episodes", type=positive_int, default=100,
                    help="eval-split worlds its figures are measured on (default %(default)s)")
    sh.add_argument("--reverse-to-turn", action=argparse.BooleanOptionalAction,
                    help="the output stage: turn where the policy would reverse (default: the checkpoint's)")
    sh.set_defaults(func=_ship)
    off = sub.add_parser("offline", help="learn from a site's logged episodes (gateway journal and recordings)")
    add_data_arg(off)
    off.add_argument("--out", type=Path, required=True,
                     help="the folder for the learned policy.onnx, sac.pt and summary.json")
    off.add_argument("--updates", type=positive_int, default=5000, help="gradient updates (default %(default)s)")
    off.add_argument("--seed", type=int, default=0, help="torch's and the replay buffer's seed (default %(default)s)")
    off.add_argument("--no-progress", action="store_true", help="no progress bar over the updates on stderr")
    off.set_defaults(func=_offline)
    mo = sub.add_parser("motors", help="the fleet's and each robot's wheel gain ratio, from a site's recordings")
    add_data_arg(mo)
    mo.add_argument("--at-least", type=int,
                    help="episodes that measured the motors, for a fleet figure (default: as the online learner)")
    mo.add_argument("--calibrate", type=Path,
                    help="a control policy .onnx to write calibrated with the fleet's scale (with --out)")
    mo.add_argument("--out", type=Path, help="where the calibrated model goes (with --calibrate)")
    mo.add_argument("--json", action="store_true", help="print JSON for scripts")
    mo.set_defaults(func=_motors)
