"""The labeler process on a real site (fleet up in a subprocess, `python -m services.labeler` in another):
an uploaded episode with camera frames and depth is labelled end to end, its label blob is served and
matches the simulator's floor; an episode without depth is skipped with the reason; a SIGKILLed labeler
comes back with its state and labels what was accepted while it was down, each episode once."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from bus import client, keys
from bus.domain import fold
from bus.journal import read_events
from contracts.labels import LabelSet
from fleet.camera_data import camera_recording, rendered_frames
from fleet.testing import LocalSite, synthetic_recording, wait_until
from services.labeler.domain import DOMAIN
from services.perception.dataset import world_seeds
from services.perception.metrics import confusion, miou


def wait(pred, timeout=30.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.2)


class LabelerProcess:
    def __init__(self, data: Path):
        self.log = data.parent / f"labeler-{time.monotonic_ns()}.log"
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen([sys.executable, "-m", "services.labeler", "--data", str(data)],
                                         stdout=log, stderr=subprocess.STDOUT)

    def text(self) -> str:
        return self.log.read_text()

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(30)


def labeler(site: LocalSite, command: str, body: dict | None = None):
    return client.call(site.admin(), keys.command("labeler", command), body, timeout=10, retry_s=15)


def test_the_labeler_labels_an_uploaded_episode_end_to_end(tmp_path):
    fs, depth = rendered_frames(world_seeds("eval", 2), 3, seed=11)
    data = tmp_path / "site"
    with LocalSite(data) as site:
        alice = site.add_user("alice", "alice-password")
        rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"],
                                              "episodes": 4})["request_id"]

        def recording(rgb, d, seed):
            claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
            rec = camera_recording("alice", claim["claim_id"], rid, rgb, d, seed=seed)
            res = client.upload(alice, "alice", claim["claim_id"], rec)
            assert res["accepted"], res
            return res["sha"]

        first = recording(fs.rgb, depth, seed=1)  # accepted before the labeler is up: it catches up
        lab = LabelerProcess(data)
        try:
            wait(lambda: site.online("labeler"), what="the labeler online")
            no_depth = recording(fs.rgb[:2], None, seed=2)
            st = wait(lambda: (s := labeler(site, "status"))["labeled"] + s["skipped"] == 2 and s, what="labels")
            assert st["labeled"] == 1 and st["skipped"] == 1 and st["frames"] == len(fs), (st, lab.text())
            eps = {e["sha"]: e for e in labeler(site, "episodes")}
            assert eps[first]["status"] == "labeled" and eps[first]["depth"] == "recorded"
            assert eps[no_depth]["status"] == "skipped" and "no recorded depth" in eps[no_depth]["reason"]

            # The label blob is served on the bus and is the floor the simulator rendered.
            labels = LabelSet.from_bytes(client.fetch(site.admin(), keys.blob(eps[first]["labels"])))
            assert labels.meta["recording"] == first and len(labels) == len(fs)
            assert miou(confusion(labels.mask, fs.gt)) > 0.97

            listed = labeler(site, "datasets")
            assert [(d["name"], d["episodes"], d["frames"]) for d in listed] == [("all", 1, len(fs))]
            ds = labeler(site, "dataset.create", {"note": "first"})
            assert ds["name"] == "labels-v1" and ds["episodes"] == 1

            # SIGKILL, an upload while it is down, a restart: the state is back, the new one labelled once.
            lab.stop(signal.SIGKILL)
            third = recording(fs.rgb[3:], depth[3:], seed=3)
            lab = LabelerProcess(data)
            st = wait(lambda: (s := labeler(site, "status"))["labeled"] == 2 and s, what="the third labelled")
            assert st["skipped"] == 1 and st["datasets"] == 1 and st["frames"] == len(fs) + 3
            eps = labeler(site, "episodes")
            assert sorted(e["sha"] for e in eps) == sorted([first, no_depth, third])
            shown = labeler(site, "dataset.show", {"name": "all"})
            assert [i["recording"] for i in shown["items"]] == [first, third]

            # A recording whose frames do not decode is skipped with the reason, and blocks nothing.
            claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
            bad = client.upload(alice, "alice", claim["claim_id"],
                                synthetic_recording("alice", claim["claim_id"], rid, seed=9))["sha"]
            wait(lambda: labeler(site, "status")["skipped"] == 2, what="the bad one skipped")
            labeler_eps = labeler(site, "episodes")
            reason = next(e["reason"] for e in labeler_eps if e["sha"] == bad)
            assert "not a decodable image" in reason
        finally:
            assert lab.stop() == 0, lab.text()
        # The journal rebuilds the same state offline (what `fleet replay state labeler` folds).
        f = fold(DOMAIN, read_events(data / "labeler" / "journal"))
        assert sorted(f.state.episodes) == sorted([first, no_depth, third, bad])
        assert list(f.state.datasets) == ["labels-v1"]
        assert f.state.gateway_seq == max(e["gateway_seq"] for e in labeler_eps)
