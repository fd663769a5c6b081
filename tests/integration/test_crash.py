"""SIGKILL of a service (the gateway in the middle of uploads, the registry in the middle of
publishes) loses nothing acknowledged and doubles nothing; a restart rebuilds the same state from
the journal."""

import threading
import time
from collections.abc import Callable, Sized

from bus import client, keys, policies
from bus.errors import FleetError
from fleet.testing import LocalSite, synthetic_recording, tiny_policy_onnx

UPLOADS = 40
VERSIONS = 20


def acknowledged(call: Callable[[], dict]) -> dict:
    """`call` (a command with a fixed command id) asked again on silence until it is answered."""
    while True:
        try:
            return call()
        except FleetError as e:
            assert e.code == "unavailable", e
            time.sleep(0.2)


def kill_during(site: LocalSite, service: str, stream: Callable[[Callable[[int], None]], None], acked: Sized,
                at: tuple[int, ...] = (3, 12, 21), slack: int = 2) -> int:
    """Runs `stream(gate)` in a thread and SIGKILLs `service` each time `acked` reaches a count of
    `at` (`fleet up --restart` starts it again); returns the kills. The stream calls `gate(i)`
    before its item i: it goes on at once unless a kill point `slack` items behind it has not been
    carried out yet (on a loaded machine this thread may look only every ~0.1 s while the stream
    goes on at ~100/s), so that every kill lands mid-stream, while a command is in flight."""
    kills = 0
    done = threading.Condition()

    def gate(i: int) -> None:
        with done:
            done.wait_for(lambda: kills >= sum(n + slack <= i for n in at), timeout=60)

    worker = threading.Thread(target=stream, args=(gate,))
    worker.start()
    for n in at:
        while worker.is_alive() and len(acked) < n:
            time.sleep(0.01)
        if worker.is_alive():
            site.kill(service)
            with done:
                kills += 1
                done.notify_all()
            time.sleep(0.5)
    worker.join(timeout=240)
    assert not worker.is_alive()
    return kills


def test_gateway_sigkill_during_uploads(tmp_path):
    with LocalSite(tmp_path / "site", restart=True) as site:
        alice = site.add_user("alice", "alice-password")
        rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"],
                                              "episodes": UPLOADS})["request_id"]
        acked: dict[int, str] = {}
        attempts: dict[int, int] = {}

        def upload_one(i: int) -> dict:
            attempts[i] = attempts.get(i, 0) + 1
            claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"},
                                   command_id=f"claim-{i}", timeout=3)
            rec = synthetic_recording("alice", claim["claim_id"], rid, seed=i, frame_bytes=20_000)
            return client.upload(alice, "alice", claim["claim_id"], rec, command_id=f"upload-{i}", timeout=3)

        def upload_all(gate: Callable[[int], None]) -> None:
            for i in range(UPLOADS):  # each step retried with the same command ids until it is acknowledged
                gate(i)
                acked[i] = acknowledged(lambda i=i: upload_one(i))["sha"]

        assert kill_during(site, "gateway", upload_all, acked) == 3 and len(acked) == UPLOADS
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


def test_registry_sigkill_during_publishes(tmp_path):
    with LocalSite(tmp_path / "site", restart=True) as site:
        robot = site.add_user("alice", "alice-password")
        acked: dict[int, dict] = {}
        attempts: dict[int, int] = {}

        def publish(i: int) -> dict:
            attempts[i] = attempts.get(i, 0) + 1
            model, spec = tiny_policy_onnx(scale=1.0 + i / 10)
            # every third one promoted: the live version must survive the kills too
            return client.call(site.admin(), keys.command("registry", "publish"),
                               {"kind": "control", "spec": spec, "promote": i % 3 == 0}, bulk=model,
                               command_id=f"publish-{i}", timeout=3)

        def publish_all(gate: Callable[[int], None]) -> None:
            for i in range(VERSIONS):
                gate(i)
                acked[i] = acknowledged(lambda i=i: publish(i))

        assert kill_during(site, "registry", publish_all, acked, at=(2, 7, 12)) == 3
        assert any(n > 1 for n in attempts.values()), "no publish had to be retried: the kill missed"
        listed = acknowledged(lambda: client.call(site.admin(), keys.command("registry", "list"), {"kind": "control"},
                                                  timeout=3))
        # every acknowledged version, once, numbered in the order published, the same model behind each
        assert [(v["version"], v["sha"]) for v in listed] == [(a["version"], a["sha"]) for a in acked.values()]
        assert [v["version"] for v in listed] == [f"control-v{i + 1}" for i in range(VERSIONS)]
        last_promoted = acked[max(i for i in acked if i % 3 == 0)]["version"]
        assert acknowledged(lambda: policies.live(robot, "control", timeout=3))["version"] == last_promoted
        before = listed

    with LocalSite(tmp_path / "site") as again:
        assert client.call(again.admin(), keys.command("registry", "list"), {"kind": "control"}, retry_s=10) == before
