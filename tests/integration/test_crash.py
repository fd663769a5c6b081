"""SIGKILL of the gateway in the middle of uploads loses nothing acknowledged and doubles nothing;
a restart rebuilds the same state from the journal."""

import threading
import time

from fleet import client
from fleet.errors import FleetError
from fleet.testing import LocalSite, synthetic_recording

UPLOADS = 40


def test_gateway_sigkill_during_uploads(tmp_path):
    with LocalSite(tmp_path / "site", restart=True) as site:
        alice = site.add_user("alice", "alice-password")
        rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"],
                                              "episodes": UPLOADS})["request_id"]
        acked: dict[int, str] = {}
        attempts: dict[int, int] = {}

        def upload_all() -> None:
            for i in range(UPLOADS):
                claim_cmd = f"claim-{i}"
                while True:  # retry each step with the same command id until it is acknowledged
                    attempts[i] = attempts.get(i, 0) + 1
                    try:
                        claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"},
                                               command_id=claim_cmd, timeout=3)
                        rec = synthetic_recording("alice", claim["claim_id"], rid, seed=i, frame_bytes=20_000)
                        res = client.upload(alice, "alice", claim["claim_id"], rec,
                                             command_id=f"upload-{i}", timeout=3)
                        acked[i] = res["sha"]
                        break
                    except FleetError as e:
                        assert e.code == "unavailable", e
                        time.sleep(0.2)

        worker = threading.Thread(target=upload_all)
        worker.start()
        kills = 0
        # Kill it three times, each in the middle of the stream of uploads; the last well before its end (on a
        # loaded machine this thread may look only every ~0.1 s, while uploads go on at ~100/s).
        for at in (3, 12, 21):
            while worker.is_alive() and len(acked) < at:
                time.sleep(0.01)
            if worker.is_alive():
                site.kill("gateway")
                kills += 1
                time.sleep(0.5)
        worker.join(timeout=240)
        assert not worker.is_alive()
        assert kills == 3 and len(acked) == UPLOADS
        assert any(n > 1 for n in attempts.values()), "no command had to be retried: the kill missed"

        episodes = site.gateway("episodes")
        shas = [e["sha"] for e in episodes]
        assert sorted(shas) == sorted(acked.values())  # every acknowledged upload, none twice
        assert len(set(shas)) == UPLOADS
        assert site.gateway("stats")["alice"]["accepted"] == UPLOADS
        before = (site.gateway("status"), site.gateway("stats"), site.gateway("request.list"))

    # A cold restart of the whole site rebuilds the same state from the journal.
    with LocalSite(tmp_path / "site") as again:
        after = (again.gateway("status"), again.gateway("stats"), again.gateway("request.list"))
    assert after == before
