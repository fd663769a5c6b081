"""Simulated robots in backbone mode, off the bus: the robot's full stack, camera image -> JPEG -> perception
backbone -> floor boundary -> control policy, with the shipped policy and the shipped backbone."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from bus import recording
from contracts.labels import decode_jpeg
from contracts.policy.worlds import WorldPlan
from robots.app.policy import PolicyRunner
from robots.sim.drive import SimDrive
from sim.gaps import Gaps

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "services" / "learner" / "pretrained" / "policy.onnx"
BACKBONE = ROOT / "services" / "perception" / "pretrained" / "backbone.onnx"


@pytest.fixture(autouse=True)
def _egl():
    os.environ.setdefault("MUJOCO_GL", "egl")


def drive(d: SimDrive, backbone: tuple[str, PolicyRunner] | None) -> bytes:
    assert d.begin("req", f"alice/c{d.episodes}", "control-v1", "t", lambda: True, PolicyRunner(POLICY), backbone) == []
    while d.step():
        pass
    data = d.review()
    assert data is not None
    return data


def test_the_policy_reads_the_backbones_boundary_on_each_camera_frame():
    backbone = PolicyRunner(BACKBONE)
    d = SimDrive("alice", "alice-r0", 0, seed=4, plan=WorldPlan(gaps=Gaps()), camera=True, depth=False,
                 max_duration_s=8)
    data = drive(d, ("perception-v3", backbone))
    insp = recording.inspect(data)
    assert insp.rejection is None and insp.meta.mode == "policy"
    assert "/camera/depth" not in insp.message_counts  # depth only with --camera
    frames = {t: m for _, t, m in recording.messages(data, ["/camera/image"])}
    steps = [(t, m) for _, t, m in recording.messages(data, ["/policy"])]
    assert len(steps) == insp.meta.steps > 10
    assert {m["backbone"] for _, m in steps} == {"perception-v3"} and {m["version"] for _, m in steps} == {"control-v1"}
    for t, m in steps[:: max(1, len(steps) // 8)]:
        rgb = decode_jpeg(frames[t])  # RGB, as the app hands it to the backbone
        want = backbone.run(image=(rgb.astype(np.float32) / 255)[None])["boundary"][0]
        np.testing.assert_allclose(m["observation"][-32:], want, atol=1e-6)  # the newest frame's features


def test_ground_truth_mode_records_no_backbone_and_a_backbone_needs_the_camera():
    d = SimDrive("alice", "alice-r0", 0, seed=4, plan=WorldPlan(gaps=Gaps()), max_duration_s=3)
    steps = [m for _, _, m in recording.messages(drive(d, None), ["/policy"])]
    assert steps and not any("backbone" in m for m in steps)
    with pytest.raises(ValueError, match="needs the camera"):
        drive(d, ("perception-v1", PolicyRunner(BACKBONE)))
