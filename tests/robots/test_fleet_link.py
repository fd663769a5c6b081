"""The robot's bus link: presence, notifications, lease renewal, and the outbox (a recording made with the
router down is uploaded when the site is back, exactly once)."""

from __future__ import annotations

import time

from bus import client, keys
from fleet.testing import LocalSite, free_port, synthetic_recording, wait_until
from robots.app.fleet_link import FleetLink, Outbox

PASSWORD = "alice-password"


def wait(pred, timeout=30.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.1)


def test_recorded_offline_uploaded_once_when_the_site_is_back(tmp_path):
    data, port = tmp_path / "site", free_port()
    with LocalSite(data, port=port) as site:
        alice = site.add_user("alice", PASSWORD)
        rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"], "episodes": 1,
                                              "lease_s": 600.0})["request_id"]
        claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
        cfg = site.user_config("alice", PASSWORD)
    # The site is down. The robot starts (no router to reach), records and submits.
    rec = synthetic_recording("alice", claim["claim_id"], rid, steps=30, seed=7)
    link = FleetLink(cfg, "alice", "r1", tmp_path / "outbox", retry_s=0.5).start()
    sha = link.submit(claim["claim_id"], rec)
    time.sleep(2.0)
    assert sha not in link.results
    assert [i.sha for i in link.outbox.pending()] == [sha]
    link.close()  # the robot is switched off with the recording still queued
    assert [i.sha for i in Outbox(tmp_path / "outbox").pending()] == [sha]

    with LocalSite(data, port=port) as site:
        link = FleetLink(cfg, "alice", "r1", tmp_path / "outbox", retry_s=0.5).start()
        try:
            answer = wait(lambda: link.results.get(sha), what="the upload from the outbox")
            assert answer["accepted"] is True and answer["sha"] == sha
            assert link.outbox.pending() == []
            # The same recording again (a lost answer, a crash before the delete): answered, not counted twice.
            link.submit(claim["claim_id"], rec)
            again = wait(lambda: link.outbox.pending() == [] and link.results.get(sha), what="the repeat")
            assert again["sha"] == sha
            stats = site.gateway("stats", {"user": "alice"})["alice"]
            assert stats["accepted"] == 1 and stats["recordings"] == 1
            assert len(site.gateway("episodes", {"user": "alice"})) == 1
        finally:
            link.close()


def test_a_refused_upload_moves_to_failed_with_its_reason(tmp_path):
    with LocalSite(tmp_path / "site") as site:
        site.add_user("alice", PASSWORD)
        link = FleetLink(site.user_config("alice", PASSWORD), "alice", "r1", tmp_path / "outbox",
                         retry_s=0.5).start()
        try:
            sha = link.submit("alice/no-such-claim", synthetic_recording("alice", "alice/no-such-claim", "x"))
            answer = wait(lambda: link.results.get(sha), what="the refusal")
            assert answer["error"]["code"] == "no_claim"
            assert (tmp_path / "outbox" / "failed" / f"{sha}.error").read_text().startswith("no_claim")
            assert link.outbox.pending() == []
        finally:
            link.close()


def test_outbox_write_is_atomic_and_ignores_leftovers(tmp_path):
    box = Outbox(tmp_path / "o")
    (tmp_path / "o" / "half.mcap.tmp").write_bytes(b"torn")
    (tmp_path / "o" / "orphan.mcap").write_bytes(b"no json: the crash came before the item was complete")
    box = Outbox(tmp_path / "o")
    assert not list((tmp_path / "o").glob("*.tmp"))
    sha = box.put("alice/c1", b"recording")
    assert [(i.sha, i.claim_id) for i in box.pending()] == [(sha, "alice/c1")]
    box.done(sha)
    assert box.pending() == []


def test_presence_notifications_and_the_lease_renewed_while_held(tmp_path):
    with LocalSite(tmp_path / "site") as site:
        site.add_user("alice", PASSWORD)
        link = FleetLink(site.user_config("alice", PASSWORD), "alice", "r1", tmp_path / "outbox",
                         renew_s=0.4).start()
        try:
            assert link.wait_ready(15)
            wait(lambda: any(r.ok for r in site.admin().liveliness().get(keys.live("robot", "alice/r1"), timeout=1)),
                 what="the robot's liveliness token")
            time.sleep(0.5)
            rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"],
                                                  "episodes": 1, "lease_s": 1.5})["request_id"]
            assert link.wait_news(10), "the request's notification"
            assert [r["request_id"] for r in link.requests()] == [rid]
            claim = link.claim(rid)
            time.sleep(4.0)  # well past the 1.5 s lease: only the renewals keep it
            assert site.gateway("request.list")[0]["claims"] == 1
            link.release(claim["claim_id"])
            wait(lambda: site.gateway("request.list")[0]["free"] == 1, what="the released slot")
        finally:
            link.close()


def test_a_deaf_session_is_replaced_and_the_robot_carries_on(tmp_path):
    """Deafness made real through the router: a client serves the worker's probe key and never
    answers, so the link's probes time out as on a link whose Zenoh task died (bus.watchdog)."""
    from bus.watchdog import MISSES, PERIOD_S, TIMEOUT_S

    with LocalSite(tmp_path / "site") as site:
        site.add_user("alice", PASSWORD)
        link = FleetLink(site.user_config("alice", PASSWORD), "alice", "r1", tmp_path / "outbox").start()
        try:
            assert link.bus.wait_ready(30)
            held: list = []
            silent = site.admin().declare_queryable(keys.user("alice", "probe"), held.append)
            wait(lambda: link.bus.replaced >= 1, MISSES * (PERIOD_S + TIMEOUT_S) + 20, "the session replaced")
            silent.undeclare()
            present = keys.live("robot", "alice/r1")
            wait(lambda: any(r.ok for r in site.admin().liveliness().get(present, timeout=2)), what="presence again")
            assert link.bus.call("requests") == []
            replaced = link.bus.replaced
            time.sleep(MISSES * PERIOD_S + 1)  # answered now: kept
            assert link.bus.replaced == replaced
        finally:
            link.close()
