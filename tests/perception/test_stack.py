"""The full stack in the simulator: the suite agrees with the learner's evaluation, and the shipped
backbone's boundary from the rendered camera is the simulator's own boundary within a pixel or two."""

import math
from pathlib import Path

import numpy as np
import pytest

from contracts.policy.waypoints import config_for
from fleet.studies import stack
from services.learner import evaluate as LE
from services.learner.export import OnnxPolicy
from services.perception.export import OnnxBackbone

ROOT = Path(__file__).resolve().parents[2]
BACKBONE = ROOT / "services" / "perception" / "pretrained" / "backbone.onnx"
POLICY = ROOT / "services" / "learner" / "pretrained" / "policy.onnx"


def test_gt_boundary_driver_is_the_learners_evaluation():
    policy = OnnxPolicy(POLICY)
    seeds = stack.eval_seeds(3, first=7)
    ours = stack.evaluate_driver(stack.PolicyDriver(policy, stack.gt_features), seeds)
    ref = LE.evaluate(policy, policy.spec, seeds, waypoints=config_for(policy.spec))  # as it was trained
    for k in ("success_rate", "goal_distance_m", "collision_rate", "spl"):
        assert ours[k] == pytest.approx(ref[k]), k


@pytest.mark.skipif(not BACKBONE.exists(), reason="no shipped backbone")
def test_backbone_boundary_from_the_camera_matches_the_simulators():
    from contracts.policy.observations import ObsSpec
    from sim.env import ProceduralSimEnv

    b = OnnxBackbone(BACKBONE)
    env = ProceduralSimEnv(LE.sim_config(ObsSpec("boundary", 32)), render_mode="rgb_array")
    rng = np.random.default_rng(0)
    err = []
    try:
        for s in stack.eval_seeds(3):
            obs, _ = env.reset(options={"world_seed": s})
            for _ in range(15):
                err.append(np.abs(b(env.render()[None])[0][0] - obs["boundary"]).mean() * 90)
                obs, _, term, trunc, _ = env.step(rng.uniform(0.2, 0.8, 2).astype(np.float32))
                if term or trunc:
                    break
    finally:
        env.close()
    assert np.mean(err) < 1.5, np.mean(err)  # px of the 90-row image


@pytest.mark.skipif(not BACKBONE.exists(), reason="no shipped backbone")
def test_the_robots_policy_driver_runs_the_backbone_contract():
    # robots/app/policy.py feeds the backbone's first input an image [1, 90, 160, 3] in [0, 1] and
    # the policy its first output: that must be the boundary the policy was trained on.
    from contracts.policy.observations import ObsSpec
    from robots.app.policy import PolicyDriver, PolicyRunner
    from sim.env import ProceduralSimEnv

    driver = PolicyDriver(PolicyRunner(POLICY), "control-v1", backbone=PolicyRunner(BACKBONE))
    env = ProceduralSimEnv(LE.sim_config(ObsSpec("boundary", 32)), render_mode="rgb_array")
    try:
        obs, _ = env.reset(options={"world_seed": stack.eval_seeds(1, first=3)[0]})
        d, a = (float(v) for v in obs["goal"])  # the goal from the start pose, in the start frame
        o = driver.observe((0.0, 0.0, 0.0), (d * math.cos(a), d * math.sin(a)), env.render().astype(np.float32) / 255)
    finally:
        env.close()
    features = o.reshape(driver.spec.history, -1)[-1, 2:]
    assert np.abs(features - obs["boundary"]).mean() * 90 < 2.0
    left, right = driver.act(o)
    assert -1 <= left <= 1 and -1 <= right <= 1


@pytest.mark.skipif(not BACKBONE.exists(), reason="no shipped backbone")
def test_the_backbone_needs_rgb_not_bgr():
    # The contract is RGB (sim.render, the labeler's decode_jpeg); OpenCV decodes to BGR. Fed BGR,
    # the shipped backbone's boundary is far off: a robot must convert.
    from services.perception.dataset import render, world_seeds
    from services.perception.train import onnx_figures

    fs = render(world_seeds("eval", 4), 5, seed=2)
    rgb = onnx_figures(BACKBONE, fs.rgb, fs.gt)
    bgr = onnx_figures(BACKBONE, np.ascontiguousarray(fs.rgb[..., ::-1]), fs.gt)
    assert rgb["miou"] > 0.97 and rgb["boundary_mae_px"] < 1.0
    assert bgr["miou"] < 0.8 and bgr["boundary_mae_px"] > 5.0, bgr
