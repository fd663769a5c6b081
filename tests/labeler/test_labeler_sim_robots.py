"""Sim robots with `--camera` on a real site (fleet up in a subprocess, `python -m robots.sim` and
`python -m services.labeler` in others): they drive a teleop request, their recordings (camera JPEGs and
the depth rendered with each frame) are accepted, the labeler labels every frame from the recorded depth,
and the labels match the floor the simulator rendered.

The ground truth: the episodes are deterministic by (seed, robot, episode number), so each accepted one is
driven again here, off the bus, with the same code (robots.sim.drive.SimDrive) and the simulator's floor
mask taken with every frame; that the replay renders the same images (the JPEG bytes) and the same depth as
the recording holds is checked first, so the masks are those of the frames the robots recorded."""

from __future__ import annotations

import base64
import json

import numpy as np

from bus import client, keys, recording
from contracts.labels import LabelSet
from contracts.policy.worlds import WorldPlan
from fleet.testing import LocalSite, LoggedProcess, wait_until
from robots.sim.drive import SimDrive
from services.perception.metrics import confusion, miou

PASSWORD = "alice-password"
MAX_DURATION_S = 20.0
SEED = 0


def wait(pred, timeout=60.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.3)


def replay(robot: str, index: int, recorded_jpegs: list[bytes],
           tries: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The robot's episodes driven again (episode 0, 1, ...) until one renders `recorded_jpegs`; its floor masks
    and depth images, one per frame."""
    d = SimDrive("alice", robot, index, seed=SEED, plan=WorldPlan(), camera=True, max_duration_s=MAX_DURATION_S)
    for _ in range(tries):
        d.begin("req", f"alice/c{d.episodes}", "teleop", "t", lambda: True)
        floors, depths = [], []
        while True:
            more = d.step()
            cam = d.rig.camera if d.rig is not None else None
            if cam is not None and cam.last_ns == d.now_ns and cam.last is not None:
                floors.append(cam.last.floor)
                depths.append(cam.last.depth)
            if not more:
                break
        data = d.review()
        if data is None:
            continue
        mine = [base64.b64decode(m["data"]) for _, _, m in recording.messages(data, ["/camera/image"])]
        if mine == recorded_jpegs:
            return floors, depths
    raise AssertionError(f"{robot}: no replayed episode renders the recorded frames")


def test_sim_robots_with_a_camera_record_depth_that_the_labeler_labels(tmp_path):
    data = tmp_path / "site"
    with LocalSite(data) as site:
        alice = site.add_user("alice", PASSWORD)
        lab = LoggedProcess(tmp_path / "labeler.log", ["-m", "services.labeler", "--data", str(data)])
        workers = tmp_path / "workers.json"
        workers.write_text(json.dumps({"alice": PASSWORD}))
        report = tmp_path / "report.json"
        sim = LoggedProcess(tmp_path / "sim.log", [
            "-m", "robots.sim", "--data", str(data), "--workers", str(workers), "--robots-per-user", "2",
            "--max-duration", str(MAX_DURATION_S), "--max-episodes", "1", "--seed", str(SEED), "--camera",
            "--report", str(report)])
        try:
            wait(lambda: site.online("labeler"), what="the labeler online")
            wait(lambda: len(list(site.admin().liveliness().get(keys.live("robot", "alice/**"), timeout=1))) == 2,
                 what="both robots present")
            rid = site.gateway("request.create", {"policy": "teleop", "task": "drive to the goal",
                                                  "users": ["alice"], "episodes": 2})["request_id"]
            assert sim.proc.wait(120) == 0, sim.text()
            eps = [e for e in site.gateway("episodes", {"user": "alice"}) if e["accepted"]]
            assert sorted(e["robot"] for e in eps) == ["alice-r0", "alice-r1"]
            assert {e["request_id"] for e in eps} == {rid}

            def status():
                return client.call(site.admin(), keys.command("labeler", "status"), None, timeout=10, retry_s=15)

            st = wait(lambda: (s := status())["labeled"] + s["skipped"] == 2 and s, timeout=120, what="both labelled")
            assert st["labeled"] == 2 and st["skipped"] == 0, (st, lab.text())
            labeled = {e["sha"]: e for e in client.call(site.admin(), keys.command("labeler", "episodes"), None,
                                                         timeout=10, retry_s=15)}
            # The label blobs, as the labeler serves them on the bus.
            label_sets = {sha: LabelSet.from_bytes(client.fetch(site.admin(), keys.blob(e["labels"])))
                          for sha, e in labeled.items()}
        finally:
            sim.stop()
            assert lab.stop() == 0, lab.text()

        started = {r["robot"]: r["episodes_started"] for r in json.loads(report.read_text())["robots"]}
        masks, truth = [], []
        for e in eps:
            rec = client.fetch(alice, keys.user("alice", "recording", e["sha"]))
            counts = recording.inspect(rec).message_counts
            n = counts["/camera/image"]
            assert n > 10 and counts["/camera/depth"] == n  # a depth image with every frame
            info = labeled[e["sha"]]
            assert info["status"] == "labeled" and info["depth"] == "recorded" and info["frames"] == n, info
            labels = label_sets[e["sha"]]
            assert labels.meta["recording"] == e["sha"] and len(labels) == n

            images = [(t, base64.b64decode(m["data"])) for _, t, m in recording.messages(rec, ["/camera/image"])]
            floors, depths = replay(e["robot"], int(e["robot"].rsplit("-r", 1)[1]), [j for _, j in images],
                                    tries=started[e["robot"]])
            recorded_depth = [recording.decode_depth(m) for _, _, m in recording.messages(rec, ["/camera/depth"])]
            for mine, theirs in zip(depths, recorded_depth, strict=True):  # the replay rendered the same depth
                assert np.abs(np.clip(mine, 0, 65.535) - theirs).max() <= 0.0005 + 1e-6
            index = {t: i for i, (t, _) in enumerate(images)}
            masks.append(labels.mask)
            truth.append(np.stack([floors[index[int(t)]] for t in labels.t_ns]))
        score = miou(confusion(np.concatenate(masks), np.concatenate(truth)))
        print(f"labels vs the simulator's floor: mIoU {score:.4f} over {sum(len(m) for m in masks)} frames")
        assert score > 0.9
