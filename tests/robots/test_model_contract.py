"""The shipped models carry their whole contract (contracts.policy.model_contract), the robot's code reads
it and refuses what it cannot meet, and the shipped stack driven from the files and the robot's code
alone (robots/app/policy.py, contracts.policy, the simulator; no services, no torch) reproduces the
project's own figures: the learner's evaluation episode by episode, the perception service's boundary
frame by frame."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import onnx
import pytest

from bus import onnx_export
from contracts.policy.model_contract import BACKBONE_FORMAT, POLICY_FORMAT, BackboneContract, PolicyContract
from contracts.policy.observations import ObsSpec
from contracts.policy.waypoints import WaypointConfig, config_for
from robots.app.policy import PolicyDriver, PolicyRunner
from services.learner import calibration as C
from services.learner import evaluate as E
from services.learner.export import OnnxPolicy, export_onnx
from services.learner.sac import Actor
from services.perception import export as PE
from services.perception.export import OnnxBackbone
from services.perception.unet import UNet, UNetConfig
from sim.envspec import split_seeds

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "services" / "learner" / "pretrained" / "policy.onnx"
RAYS = ROOT / "services" / "learner" / "pretrained" / "depthrays" / "policy.onnx"
BACKBONE = ROOT / "services" / "perception" / "pretrained" / "backbone.onnx"
#: 5 of the 100 eval worlds of the shipped figures: the first 3 (reached), the 25th (a timeout) and the 77th (a
#: collision), so that every outcome has to agree
SEEDS = [*split_seeds("eval", 3), split_seeds("eval", 1, first=24)[0], split_seeds("eval", 1, first=76)[0]]


def test_every_shipped_file_carries_its_whole_contract():
    for path in (POLICY, RAYS):
        m = onnx.load(str(path))
        meta = {p.key: p.value for p in m.metadata_props}
        c = PolicyContract.read(meta)
        assert meta["contract"] == POLICY_FORMAT and c.version and meta["version"] == c.version
        inputs, outputs = json.loads(meta["inputs"]), json.loads(meta["outputs"])
        assert inputs["obs"]["shape"] == ["N", c.spec.dim] and inputs["obs"]["dtype"] == "float32"
        assert outputs["wheels"]["shape"] == ["N", 2] and outputs["wheels"]["range"] == [-1.0, 1.0]
        assert {"tracked_pose", "history"} <= set(json.loads(meta["requires"]))
        assert "unicycle" in meta["inside"]
        assert "Must run beside it" in m.doc_string and c.version in m.doc_string
    ours = PolicyContract.read(onnx_export.metadata_of(POLICY))
    assert ours.spec.toward == "waypoints" and "waypoint_guide" in ours.requires
    assert ours.waypoints == WaypointConfig() and "waypoint_guide" in onnx.load(str(POLICY)).doc_string
    assert "waypoint_guide" not in PolicyContract.read(onnx_export.metadata_of(RAYS)).requires

    m = onnx.load(str(BACKBONE))
    meta = {p.key: p.value for p in m.metadata_props}
    b = BackboneContract.read(meta)
    assert meta["contract"] == BACKBONE_FORMAT and b.version == "unet-b8-train-envs72-seed0-epoch49"
    assert b.image is not None and b.image.shape == ("N", 90, 160, 3) and b.image.range == (0.0, 1.0)
    assert (b.image.channels, b.image.layout, b.image.dtype) == ("RGB", "NHWC", "float32")
    assert b.columns == ours.columns
    assert "[0, 1]" in m.doc_string and "RGB" in m.doc_string and "NHWC" in m.doc_string
    assert json.loads(Path(BACKBONE.parent / "meta.json").read_text())["onnx_bytes"] == BACKBONE.stat().st_size


def test_every_new_export_has_its_contract_and_a_version(tmp_path):
    spec = ObsSpec("boundary", 32, toward="waypoints")
    path = export_onnx(Actor(spec.dim, 16).eval(), spec, tmp_path / "p.onnx")  # given no version
    m = onnx.load(str(path))
    c = PolicyContract.read({p.key: p.value for p in m.metadata_props})
    assert c.version.startswith("ours-") and len(c.version) == len("ours-") + 12
    assert c.waypoints == WaypointConfig() and "waypoint_guide" in c.requires and m.doc_string == c.doc()
    b = PE.export_onnx(UNet(UNetConfig()).eval(), tmp_path / "b.onnx")
    m = onnx.load(str(b))
    bc = BackboneContract.read({p.key: p.value for p in m.metadata_props})
    assert bc.version.startswith("unet-") and bc.image is not None and bc.image.range == (0.0, 1.0)
    assert m.doc_string == bc.doc() and PE.SPEC["inputs"]["image"]["channels"] == "RGB"


def test_calibration_keeps_the_contract_and_says_the_scale():
    once = C.calibrated(POLICY.read_bytes(), (1.0, 0.8))
    m = onnx.load_model_from_string(once)
    meta = {p.key: p.value for p in m.metadata_props}
    c = PolicyContract.read(meta)
    assert c.wheel_scale == (1.0, 0.8) and meta["wheel_scale"] == "1,0.8" and "wheel_scale" in meta["inside"]
    assert c.version == PolicyContract.read(onnx_export.metadata_of(POLICY)).version
    assert "wheel_scale" in m.doc_string and c.spec.toward == "waypoints"
    back = {p.key: p.value for p in onnx.load_model_from_string(C.calibrated(once, (1.0, 1.0))).metadata_props}
    assert "wheel_scale" not in back["inside"] and back["wheel_scale"] == "1,1"


def _restamped(tmp_path: Path, source: Path, **changes: str) -> PolicyRunner:
    m = onnx.load(str(source))
    meta = {p.key: p.value for p in m.metadata_props} | changes
    out = tmp_path / f"{len(list(tmp_path.iterdir()))}.onnx"
    onnx_export.stamp(m, meta, m.doc_string)
    onnx.save(m, str(out))
    return PolicyRunner(out)


def test_the_robot_refuses_what_it_cannot_meet(tmp_path, caplog):
    boundary = np.full(32, 0.5, np.float32)
    policy, backbone = PolicyRunner(POLICY), PolicyRunner(BACKBONE)
    with pytest.raises(ValueError, match="contract is 'openbot-fleet/control-policy/2'"):
        PolicyDriver(_restamped(tmp_path, POLICY, contract="openbot-fleet/control-policy/2"), "v",
                     features=lambda: boundary)
    with pytest.raises(ValueError, match="requires 'lidar'"):
        PolicyDriver(_restamped(tmp_path, POLICY, requires='["tracked_pose", "lidar"]'), "v",
                     features=lambda: boundary)
    with pytest.raises(ValueError, match="guide does not have"):
        PolicyDriver(_restamped(tmp_path, POLICY, waypoints='{"look_m": 3.0, "teleport": true}'), "v",
                     features=lambda: boundary)
    # a backbone fed 0..255, or BGR, or NCHW: refused when it is loaded, not found out by a crash
    b = BackboneContract.read(backbone.metadata)
    for change in ({"range": [0, 255]}, {"channels": "BGR"}, {"layout": "NCHW"}):
        image = {**b.image.to_json(), **change}  # type: ignore[union-attr]
        wrong = _restamped(tmp_path, BACKBONE, inputs=json.dumps({"image": image}))
        with pytest.raises(ValueError, match=f"differs in \\['{next(iter(change))}'\\]"):
            PolicyDriver(policy, "v", backbone=wrong)
    cols = ",".join(str(c) for c in range(32))
    with pytest.raises(ValueError, match="boundary columns"):
        PolicyDriver(policy, "v", backbone=_restamped(tmp_path, BACKBONE, columns=cols))
    # and a frame of 0..255 or of another size, at run time
    driver = PolicyDriver(policy, "v", backbone=backbone)
    driver.reset((3.0, 0.0))
    frame = np.full((90, 160, 3), 0.5, np.float32)
    driver.observe((0.0, 0.0, 0.0), (3.0, 0.0), frame)
    with pytest.raises(ValueError, match=r"in \[127.5, 127.5\]; the backbone takes \[0, 1\]"):
        driver.observe((0.0, 0.0, 0.0), (3.0, 0.0), frame * 255)
    with pytest.raises(ValueError, match="resize it first"):
        driver.observe((0.0, 0.0, 0.0), (3.0, 0.0), np.full((48, 64, 3), 0.5, np.float32))
    # a policy trained toward waypoints, told to drive without them: it runs, and says so
    with caplog.at_level(logging.WARNING, logger="robots.app.policy"):
        PolicyDriver(policy, "told-no-waypoints", features=lambda: boundary, waypoints=False)
        PolicyDriver(policy, "told-no-waypoints", features=lambda: boundary, waypoints=False)
    assert caplog.text.count("trained toward the waypoint guide") == 1  # once, not once per episode
    with pytest.raises(ValueError, match="reads rays, not a backbone's floor boundary"):
        PolicyDriver(PolicyRunner(RAYS), "v", backbone=backbone)
    # the guide is built with the config the file names
    slow = _restamped(tmp_path, POLICY, waypoints=json.dumps({"look_m": 1.5}))
    assert PolicyDriver(slow, "v", features=lambda: boundary)._waypoints == WaypointConfig(look_m=1.5)


ROBOT_SIDE = textwrap.dedent('''
    import json, math, sys
    import numpy as np
    from contracts.policy.observations import ObsSpec
    from robots.app.policy import PolicyDriver, PolicyRunner
    from sim.env import ProceduralSimEnv, SimConfig
    from sim.envspec import Ranges

    policy_path, backbone_path, seeds, frames_out = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]

    def relative(start, pose):
        """A pose in the frame the episode started in, as the robot's tracking gives it (runner.relative)."""
        dx, dy = pose[0] - start[0], pose[1] - start[1]
        c, s = math.cos(start[2]), math.sin(start[2])
        return (c * dx + s * dy, -s * dx + c * dy, (pose[2] - start[2] + math.pi) % (2 * math.pi) - math.pi)

    # the learner's evaluation worlds (services.learner.evaluate.sim_config: EVAL_RANGES, wheel commands), as
    # the contract's numbers say: 32 boundary columns
    contract_features = int(PolicyRunner(policy_path).metadata["obs_features"])
    cfg = SimConfig(ranges=Ranges(obstacles_per_room=(1, 4)), action_mode="wheels", observations=("goal", "boundary"),
                    boundary_columns=contract_features)
    env = ProceduralSimEnv(cfg, render_mode="rgb_array")
    seen = {}
    driver = PolicyDriver(PolicyRunner(policy_path), "shipped", features=lambda: seen["boundary"])
    camera = PolicyDriver(PolicyRunner(policy_path), "shipped", backbone=PolicyRunner(backbone_path))
    episodes = {"world": [], "start": []}
    rgb, boundaries = [], []
    for frame_of in ("world", "start"):
        for s in seeds:
            od, _ = env.reset(seed=s, options={"world_seed": s})
            start = env.pose_estimate
            w = env.world_spec
            # in the world's frame (the learner's evaluation's), and in the frame the episode started in (a
            # robot's tracking): the guide's map is the same but for its grid's orientation
            to = (lambda p: p) if frame_of == "world" else (lambda p: relative(start, p))
            goal = to((w.goal[0], w.goal[1], 0.0))[:2]
            origin = to(start)[:2]
            driver.reset(goal, origin)
            camera.reset(goal, origin)
            steps = 0
            while True:
                seen["boundary"] = od["boundary"]
                pose = to(env.pose_estimate)
                if steps % 40 == 0 and frame_of == "world":  # a few frames through the backbone, as a robot's
                    frame = env.render()                        # camera path runs it
                    o = camera.observe(pose, goal, frame.astype(np.float32) / 255)
                    rgb.append(frame)
                    boundaries.append(o.reshape(camera.spec.history, -1)[-1, 2:])
                left, right = driver.act(driver.observe(pose, goal, None))
                od, _, terminated, truncated, info = env.step(np.array([left, right], np.float32))
                steps += 1
                if terminated or truncated:
                    break
            episodes[frame_of].append({"reason": info["reason"], "steps": steps})
    env.close()
    np.savez(frames_out, rgb=np.stack(rgb), boundary=np.stack(boundaries))
    loaded = sorted({m.split(".")[0] for m in sys.modules})
    print(json.dumps({"episodes": episodes, "guided": driver.guided, "modules": loaded}))
''')


def test_the_shipped_stack_from_the_files_and_the_robots_code_alone(tmp_path):
    frames = tmp_path / "frames.npz"
    run = subprocess.run([sys.executable, "-c", ROBOT_SIDE, str(POLICY), str(BACKBONE), json.dumps(SEEDS), str(frames)],
                         cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr[-3000:]
    robot = json.loads(run.stdout.strip().splitlines()[-1])
    # the robot side imported no service, no fleet code and no torch: the files and robots/app + contracts
    assert not {"services", "fleet", "torch", "bench"} & set(robot["modules"]), robot["modules"]
    assert robot["guided"], "the shipped policy's contract has the robot run the waypoint guide"

    # the project's own figures for the same worlds: services.learner.evaluate, as `fleet eval` runs it
    policy = OnnxPolicy(POLICY)
    ref = E.episodes(policy, policy.spec, SEEDS, waypoints=config_for(policy.spec))
    # in the evaluation's frame: the same episodes, step for step
    world = robot["episodes"]["world"]
    assert [e["reason"] for e in world] == ["goal", "goal", "goal", "timeout", "collision"]
    assert [e["reason"] == "goal" for e in world] == [bool(e["success"]) for e in ref]
    assert [e["reason"] == "collision" for e in world] == [bool(e["collision"]) for e in ref]
    assert [e["steps"] for e in world] == [int(e["steps"]) for e in ref]
    # in the robot's own frame (its tracking's: the start pose at the origin, facing +x) the guide's map grid
    # turns with the start's heading, so its cells fall differently: the easy worlds end as they do in the
    # world's frame, while the two hard ones may go either way (at this commit both reach the goal there)
    start = robot["episodes"]["start"]
    assert [e["reason"] for e in start[:3]] == ["goal"] * 3
    assert all(e["reason"] in ("goal", "timeout", "collision") for e in start)

    # the backbone's boundary on the robot's frames is services.perception's for the same frames
    got = np.load(frames)
    ours, _ = OnnxBackbone(BACKBONE)(got["rgb"])
    assert len(got["rgb"]) >= 5
    np.testing.assert_array_equal(got["boundary"], ours)
