import json
from pathlib import Path

import numpy as np
import onnx
import torch

from contracts.policy.observations import ObsSpec
from contracts.policy.unicycle import command, wheels
from services.learner import PRETRAINED, SHIPPED
from services.learner.export import DeployedPolicy, OnnxPolicy, export_onnx
from services.learner.sac import Actor


def test_onnx_equals_torch(tmp_path: Path) -> None:
    torch.manual_seed(0)
    spec = ObsSpec("boundary", 32)
    actor = Actor(spec.dim, 64).eval()
    path = export_onnx(actor, spec, tmp_path / "p.onnx", "ours", "v-test")
    obs = np.random.default_rng(0).uniform(0, 1, (17, spec.dim)).astype(np.float32)
    obs[:, spec.angle_index] = np.linspace(-np.pi, np.pi, 17)
    policy = OnnxPolicy(path)
    got = policy(obs)
    with torch.no_grad():
        want = DeployedPolicy(actor, spec)(torch.from_numpy(obs)).numpy()
    assert got.shape == (17, 2)
    np.testing.assert_allclose(got, want, atol=1e-5)
    # the graph is the unicycle plus the residual, clipped
    with torch.no_grad():
        res = actor.deterministic(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(got, np.clip(wheels(obs[:, spec.angle_index]) + res, -1, 1), atol=1e-5)
    assert policy.spec == spec
    m = onnx.load(str(path))
    meta = {p.key: p.value for p in m.metadata_props}
    assert meta["obs_kind"] == "boundary" and meta["angle_index"] == str(spec.angle_index)
    assert [i.name for i in m.graph.input] == ["obs"] and [o.name for o in m.graph.output] == ["wheels"]


def test_a_policy_trained_toward_waypoints_says_so_in_its_model_and_checkpoint(tmp_path: Path) -> None:
    import pytest

    from services.learner.export import spec_of
    from services.learner.pretrain import PretrainConfig

    spec = ObsSpec("boundary", 32, toward="waypoints")
    path = export_onnx(Actor(spec.dim, 16).eval(), spec, tmp_path / "p.onnx")
    assert OnnxPolicy(path).spec == spec and OnnxPolicy(path).spec.guided()
    assert not OnnxPolicy(path).spec.guided(False)  # told otherwise
    # a run's checkpoints carry its config: all episodes toward waypoints makes it the policy's contract
    for share, toward in ((1.0, "waypoints"), (0.5, "goal"), (0.0, "goal")):
        cfg = PretrainConfig(waypoints=share)
        assert spec_of({"config": {**cfg.__dict__, "sac": cfg.sac.__dict__}}).toward == toward
    assert spec_of({"obs": {"kind": "boundary", "features": 32, "history": 5}}).toward == "goal"  # older ones
    with pytest.raises(ValueError, match="does not see"):
        ObsSpec("rays", 11, toward="waypoints")
    with pytest.raises(ValueError, match="give goal or waypoints"):
        ObsSpec("boundary", 32, toward="sideways")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="does not see"):
        ObsSpec("rays", 11).guided(True)
    # One switch for many policies: those that do not see the boundary go straight, the rest as told.
    assert not ObsSpec("rays", 11).guided_where_it_can(True)
    assert ObsSpec("boundary", 32).guided_where_it_can(True)
    assert not ObsSpec("boundary", 32, toward="waypoints").guided_where_it_can(False)
    assert ObsSpec("boundary", 32, toward="waypoints").guided_where_it_can()


def test_reverse_to_turn_onnx_equals_torch_and_never_reverses(tmp_path: Path) -> None:
    torch.manual_seed(1)
    spec = ObsSpec("boundary", 32)
    actor = Actor(spec.dim, 64, residual_scale=1.0).eval()
    path = export_onnx(actor, spec, tmp_path / "p.onnx", "ours", "v-test", reverse_to_turn=True)
    obs = np.random.default_rng(1).uniform(0, 1, (64, spec.dim)).astype(np.float32)
    obs[:, spec.angle_index] = np.linspace(-3.0, 3.0, 64)  # goals behind too: eq. 1 reverses there
    got = OnnxPolicy(path)(obs)
    with torch.no_grad():
        want = DeployedPolicy(actor, spec, reverse_to_turn=True)(torch.from_numpy(obs)).numpy()
        res = actor.deterministic(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5)
    alpha = obs[:, spec.angle_index]
    np.testing.assert_allclose(got, command(alpha, res, reverse_to_turn=True), atol=1e-5)
    plain = command(alpha, res)
    backing = plain.mean(1) < -0.05
    # where eq. 1 + residual reverses, it stops and turns instead, the more the faster it would have backed
    assert backing.any() and (got.mean(1) >= -1e-6).all()
    added = (got[:, 1] - got[:, 0]) / 2 - (plain[:, 1] - plain[:, 0]) / 2
    np.testing.assert_allclose(added[backing], np.sign(alpha[backing]) * -plain[backing].mean(1), atol=1e-5)
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["reverse_to_turn"] == "true"


def test_the_shipped_policies_load_and_say_how_they_were_made() -> None:
    for name, path in SHIPPED.items():
        assert path.stat().st_size < 5_000_000
        policy = OnnxPolicy(path)
        assert policy(np.zeros((2, policy.spec.dim), np.float32)).shape == (2, 2)
        meta = json.loads((path.parent / "meta.json").read_text())
        assert meta["policy"] == name
        assert meta["command"].startswith("python -m services.learner.pretrain ")
        assert {"seed", "steps", "wall_s", "eval"} <= set(meta)
        assert {"success_rate", "goal_distance_m", "collision_rate", "spl"} <= set(meta["eval"])
    assert (PRETRAINED / "sac.pt").exists()
    # the shipped policy turns where it would reverse: its ONNX graph and its sac.pt (which the online
    # learner fine-tunes and exports again) agree on that
    ours = {p.key: p.value for p in onnx.load(str(SHIPPED["ours"])).metadata_props}
    sac = torch.load(PRETRAINED / "sac.pt", weights_only=False)["sac"]["config"]
    assert ours["reverse_to_turn"] == "true" and sac["reverse_to_turn"] is True
    # it was trained toward the robot's own waypoints, and every driver reads that from its model
    assert ours["obs_toward"] == "waypoints" and torch.load(PRETRAINED / "sac.pt", weights_only=False)["obs"] == {
        "kind": "boundary", "features": 32, "history": 5, "toward": "waypoints"}  # the online learner's start
    assert OnnxPolicy(SHIPPED["depthrays"]).spec.toward == "goal"
