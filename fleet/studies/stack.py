"""The full navigation stack in the simulator: camera image -> backbone -> floor boundary -> policy.

    python -m fleet.studies.stack --episodes 100 [--policy P.onnx] [--backbone B.onnx] [--out F.json]

Each eval-split world is driven twice by the same control policy (services/learner/export.py's
contract): once with the simulator's floor boundary as its features (what it was trained on, as
services.learner.evaluate measures it) and once with the boundary the backbone computes from the
robot's rendered camera image at every step (what a robot runs: robots/app/policy.py feeds the
backbone's first output to the policy the same way). Same worlds, same starts and goals, same
metrics (success rate, goal distance, collision rate, SPL). A policy trained toward waypoints
(its metadata's obs_toward) drives toward those of the robot's own map of the features it is given.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from contracts.policy.observations import History, ObsSpec
from contracts.policy.waypoints import Waypoints, config_for
from services.learner import evaluate as E
from services.learner.export import OnnxPolicy
from services.perception.export import OnnxBackbone
from sim.env import ProceduralSimEnv
from sim.envspec import Ranges, split_seeds
from sim.gaps import Gaps

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "services" / "learner" / "pretrained" / "policy.onnx"
BACKBONE = ROOT / "services" / "perception" / "pretrained" / "backbone.onnx"

Features = Callable[[ProceduralSimEnv, dict], np.ndarray]


def gt_features(env: ProceduralSimEnv, obs: dict) -> np.ndarray:
    return obs["boundary"]


def backbone_features(backbone_path: Path | bytes) -> Features:
    """The boundary the backbone gives for the env's camera image (one onnxruntime thread)."""
    b = OnnxBackbone(backbone_path)

    def features(env: ProceduralSimEnv, obs: dict) -> np.ndarray:
        rgb = env.render()
        return b(rgb[None])[0][0]

    return features


class PolicyDriver:
    """A boundary policy as a driver: (env, obs) -> wheels, its features from `features`, its
    observation history as services.learner.evaluate builds it (reset at each episode), toward the
    waypoints of the robot's own map of those features where it was trained so (or `waypoints` says)."""

    def __init__(self, policy: OnnxPolicy, features: Features, waypoints: bool | None = None):
        if policy.spec.kind != "boundary":
            raise ValueError(f"the policy reads {policy.spec.kind}, not the floor boundary")
        self.policy, self.spec, self.features = policy, policy.spec, features
        self.waypoints = config_for(self.spec, waypoints)
        self.history: History | None = None
        self.guide: Waypoints | None = None

    def reset(self) -> None:
        self.history = None

    def __call__(self, env: ProceduralSimEnv, obs: dict) -> np.ndarray:
        features = np.asarray(self.features(env, obs), np.float32)
        if self.history is None and self.waypoints is not None:  # an episode's first step: a new map
            self.guide = E.guide_of(env, self.waypoints)
        goal = obs["goal"] if self.guide is None else self.guide.goal_features(env.pose_estimate, features,
                                                                                env.tracking)
        f = self.spec.frame(np.asarray(goal, np.float32)[None], features[None])
        if self.history is None:
            self.history = History(self.spec)
            o = self.history.reset(f)
        else:
            o = self.history.push(f)
        wheels = np.asarray(self.policy(o), np.float32)[0]
        return wheels if self.guide is None else self.guide.wheels(wheels)


Driver = Callable[[ProceduralSimEnv, dict], np.ndarray]


def eval_seeds(episodes: int, first: int = 0) -> list[int]:
    return split_seeds("eval", episodes, first=first)


def run_episode(env: ProceduralSimEnv, driver: Driver, world_seed: int) -> dict[str, float]:
    """One episode of the learner's metrics (services.learner.evaluate.outcome), the wheels from
    `driver` (which may look at the camera)."""
    if hasattr(driver, "reset"):
        driver.reset()
    # seeded as the learner's evaluation is: with the sim's gaps, their noise is the same for every driver
    obs_dict, _ = env.reset(seed=world_seed, options={"world_seed": world_seed})
    while True:
        obs_dict, _, terminated, truncated, info = env.step(np.asarray(driver(env, obs_dict), np.float32))
        if terminated or truncated:
            break
    return E.outcome(env, info["reason"], float(obs_dict["goal"][0]))


def evaluate_driver(driver: Driver, seeds: list[int], ranges: Ranges = E.EVAL_RANGES,
                    gaps: Gaps | None = None,
                    on_episode: Callable[[dict[str, float]], object] | None = None) -> dict[str, float]:
    """The learner's metrics over one episode per eval world, in the learner's eval env (its
    rooms, goals and observations for a 32-column boundary policy) with the camera on; `ranges` and
    `gaps` for another distribution (the fleet's: contracts.policy.worlds.WorldPlan's); `on_episode`
    is called with each episode's metrics as it ends (a progress bar)."""
    extra = {"gaps": gaps} if gaps is not None else {}
    env = ProceduralSimEnv(E.sim_config(ObsSpec("boundary", 32), ranges, **extra), render_mode="rgb_array")
    try:
        eps = [E.reported(run_episode(env, driver, s), on_episode) for s in seeds]
    finally:
        env.close()
    mean = {k: float(np.mean([e[k] for e in eps])) for k in eps[0]}
    return {"success_rate": mean["success"], "goal_distance_m": mean["goal_distance_m"],
            "collision_rate": mean["collision"], "spl": mean["spl"], "episodes": len(eps)}


def compare(policy_path: Path, backbone: Path | bytes, episodes: int, first: int = 0) -> dict[str, dict]:
    """Ground-truth boundary and RGB stack on the same eval-split worlds."""
    policy = OnnxPolicy(policy_path)
    seeds = eval_seeds(episodes, first)
    out = {}
    for name, feats in (("gt_boundary", gt_features), ("rgb_stack", backbone_features(backbone))):
        t = time.perf_counter()
        out[name] = {**evaluate_driver(PolicyDriver(policy, feats), seeds), "wall_s": round(time.perf_counter() - t, 1)}
    return out


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    p = argparse.ArgumentParser(prog="python -m fleet.studies.stack", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, default=POLICY)
    p.add_argument("--backbone", type=Path, default=BACKBONE)
    p.add_argument("--episodes", type=int, default=100, help="eval-split worlds, one episode each")
    p.add_argument("--first", type=int, default=0, help="skip this many eval-split seeds")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    res = compare(a.policy, a.backbone, a.episodes, a.first)
    res["command"] = "python -m fleet.studies.stack " + " ".join(argv if argv is not None else
                                                                       __import__("sys").argv[1:])
    res["success_gap_points"] = 100 * (res["gt_boundary"]["success_rate"] - res["rgb_stack"]["success_rate"])
    text = json.dumps(res, indent=2)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
