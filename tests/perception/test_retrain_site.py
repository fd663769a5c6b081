"""Retraining on the fleet's labelled data, on a real site (fleet up, the labeler as its own process):
labelled episodes come back over the bus as training frames; the first backbone is published as a live
perception version; a round with too little new data trains nothing; a worse candidate is not published."""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import torch

from bus import client, keys
from fleet.camera_data import camera_recording, rendered_frames
from fleet.testing import LocalSite, wait_until
from services.perception.dataset import world_seeds
from services.perception.fleet_data import labelled_frames, live_backbone, split_by_episode
from services.perception.metrics import confusion, miou
from services.perception.retrain import RetrainConfig, RetrainState, beats, retrain_once


def wait(pred, timeout=30.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.2)


def test_beats():
    assert beats({"miou": 0.5}, None)
    assert beats({"miou": 0.91}, {"miou": 0.9}) and not beats({"miou": 0.9}, {"miou": 0.9})


def test_retrain_publishes_only_a_better_backbone(tmp_path):
    torch.set_num_threads(1)
    fs, depth = rendered_frames(world_seeds("train", 4), 10, seed=0)
    holdout, _ = rendered_frames(world_seeds("eval", 2), 4, seed=0)
    data = tmp_path / "site"
    with LocalSite(data) as site:
        alice = site.add_user("alice", "alice-password")
        rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"],
                                              "episodes": 4})["request_id"]
        for k in range(4):  # one episode per world
            claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
            sl = slice(10 * k, 10 * k + 10)
            rec = camera_recording("alice", claim["claim_id"], rid, fs.rgb[sl], depth[sl], seed=k)
            assert client.upload(alice, "alice", claim["claim_id"], rec)["accepted"]
        log = open(tmp_path / "labeler.log", "w")  # noqa: SIM115 - the child keeps it
        lab = subprocess.Popen([sys.executable, "-m", "services.labeler", "--data", str(data)],
                               stdout=log, stderr=subprocess.STDOUT)
        try:
            s = site.admin()
            wait(lambda: client.call(s, keys.command("labeler", "status"), retry_s=15)["labeled"] == 4,
                 what="4 episodes labelled")
            frames, desc = labelled_frames(s)
            assert len(frames) == 40 and desc["episodes"] == 4
            assert miou(confusion(frames.floor, fs.gt)) > 0.97  # the auto labels, back over the bus
            tr, va = split_by_episode(frames, 0.25, seed=0)
            assert len(va) == 10 and not set(tr.world) & set(va.world)

            state = RetrainState()
            cfg = RetrainConfig(min_new_frames=20, epochs=4, batch=4, lr=3e-3, seed=0, val_fraction=0.25)
            first = retrain_once(s, holdout, state, cfg, tmp_path / "work")
            assert first["published"] == "perception-v1" and first["live"] is None
            assert first["candidate"]["miou"] > 0.85
            live, model = live_backbone(s)
            assert live["version"] == "perception-v1" and live["kind"] == "perception" and live["live"]
            assert live["figures"]["miou"] == first["candidate"]["miou"]
            assert model == (tmp_path / "work" / "candidate.onnx").read_bytes()  # what robots fetch
            assert retrain_once(s, holdout, state, cfg, tmp_path / "work") is None  # no new frames

            # A candidate of one short epoch is worse than the live one: measured, not published.
            state.trained_frames = 0
            weak = retrain_once(s, holdout, state, RetrainConfig(min_new_frames=0, epochs=1, batch=20, seed=1,
                                                                 val_fraction=0.25), tmp_path / "work")
            assert weak["live"]["version"] == "perception-v1"
            assert np.isclose(weak["live"]["miou"], first["candidate"]["miou"])
            assert weak["candidate"]["miou"] < weak["live"]["miou"] and weak["published"] is None
            assert [v["version"] for v in client.call(s, keys.command("registry", "list"),
                                                      {"kind": "perception"})] == ["perception-v1"]
        finally:
            lab.send_signal(signal.SIGTERM)
            assert lab.wait(30) == 0
            log.close()
