"""The paper's loop through a real router and gateway process: request -> notify -> claim -> upload."""

import threading
import time

import pytest

from bus import client, codec, keys
from bus.errors import FleetError
from fleet.testing import LocalSite, synthetic_recording


def test_request_notify_claim_upload_close_stats(site: LocalSite):
    alice = site.add_user("alice", "alice-password")
    heard: list[dict] = []
    def hear(sample):
        heard.append({"key": str(sample.key_expr), **codec.unpack(sample.payload.to_bytes())})

    sub = alice.declare_subscriber(keys.user("alice", "notify", "**"), hear)
    time.sleep(0.5)
    req = site.gateway("request.create", {"policy": "teleop", "task": "to the kitchen", "users": ["alice"],
                                          "episodes": 1})
    rid = req["request_id"]
    deadline = time.monotonic() + 5
    while not any(h.get("request_id") == rid for h in heard) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert any(h["key"].endswith("/notify/request") and h["request_id"] == rid for h in heard), heard

    assert [r["request_id"] for r in client.as_user(alice, "alice", "requests")] == [rid]
    claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
    rec = synthetic_recording("alice", claim["claim_id"], rid, steps=20, seed=1)
    res = client.upload(alice, "alice", claim["claim_id"], rec)
    assert res["accepted"] is True and res["request_status"] == "closed"

    assert site.gateway("request.list", {"status": "closed"})[0]["request_id"] == rid
    stats = client.as_user(alice, "alice", "stats")
    assert stats == {"alice": {"recordings": 1, "total_s": pytest.approx(2.0), "accepted": 1, "rejected": 0}}
    mine = client.as_user(alice, "alice", "episodes")
    assert [e["sha"] for e in mine] == [res["sha"]]
    assert client.fetch(alice, keys.user("alice", "recording", res["sha"])) == rec
    assert any(h["key"].endswith("/notify/episode") and h["sha"] == res["sha"] for h in heard)
    sub.undeclare()


def test_rules_of_the_app_reject_with_reason_and_count(site: LocalSite):
    alice = site.add_user("alice", "alice-password")
    rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["*"], "episodes": 3})["request_id"]
    reasons = {}
    for seed, kw in enumerate([{"start_goal_m": 1.5}, {"picked_up": True}, {"stop_reason": "bored"}]):
        claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
        rec = synthetic_recording("alice", claim["claim_id"], rid, seed=seed, **kw)
        res = client.upload(alice, "alice", claim["claim_id"], rec)
        assert res["accepted"] is False
        reasons[next(iter(kw))] = res["reason"]
    assert "closer than 2.0 m" in reasons["start_goal_m"]
    assert "picked up" in reasons["picked_up"]
    assert "unknown stop reason" in reasons["stop_reason"]
    assert site.gateway("stats", {"user": "alice"})["alice"]["rejected"] == 3
    # Rejected recordings give their claim back: all three episodes are still free.
    assert site.gateway("request.list")[0]["free"] == 3


def test_two_users_race_for_one_claim_exactly_one_wins(site: LocalSite):
    sessions = {u: site.add_user(u, f"{u}-password") for u in ("alice", "bob")}
    rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice", "bob"],
                                          "episodes": 1})["request_id"]
    results: dict[str, object] = {}
    go = threading.Barrier(2)

    def race(user: str) -> None:
        go.wait()
        try:
            results[user] = client.as_user(sessions[user], user, "claim", {"request_id": rid, "robot": "r1"})
        except FleetError as e:
            results[user] = e

    threads = [threading.Thread(target=race, args=(u,)) for u in sessions]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    winners = [u for u, r in results.items() if isinstance(r, dict)]
    losers = [r for r in results.values() if isinstance(r, FleetError)]
    assert len(winners) == 1 and len(losers) == 1 and losers[0].code == "taken"


def test_expired_lease_puts_the_request_back(site: LocalSite):
    alice = site.add_user("alice", "alice-password")
    bob = site.add_user("bob", "bob-password")
    rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["*"], "episodes": 1,
                                          "lease_s": 1.0})["request_id"]
    claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
    with pytest.raises(FleetError) as e:
        client.as_user(bob, "bob", "claim", {"request_id": rid, "robot": "r2"})
    assert e.value.code == "taken"
    time.sleep(2.0)
    assert client.as_user(bob, "bob", "claim", {"request_id": rid, "robot": "r2"})["claim_id"]
    # Alice's lease is gone: her late recording is kept, rejected, and takes nothing from Bob's claim.
    rec = synthetic_recording("alice", claim["claim_id"], rid)
    res = client.upload(alice, "alice", claim["claim_id"], rec)
    assert not res["accepted"] and res["reason"].startswith("late:")
    (req,) = [r for r in site.gateway("request.list", {}) if r["request_id"] == rid]
    assert (req["status"], req["done"], req["claims"]) == ("open", 0, 1)
    with pytest.raises(FleetError) as e:  # and her lapsed claim renews nothing
        client.as_user(alice, "alice", "renew", {"claim_id": claim["claim_id"]})
    assert e.value.code == "no_claim"


def test_cancel_puts_a_claim_back_and_repeated_command_gets_first_answer(site: LocalSite):
    alice = site.add_user("alice", "alice-password")
    rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"],
                                          "episodes": 1})["request_id"]
    first = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"}, command_id="c-1")
    again = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"}, command_id="c-1")
    assert again == first
    assert site.gateway("status")["claims_active"] == 1
    client.as_user(alice, "alice", "release", {"claim_id": first["claim_id"]})
    assert site.gateway("request.list")[0]["free"] == 1


def test_same_recording_uploaded_twice_is_accepted_once(site: LocalSite):
    alice = site.add_user("alice", "alice-password")
    rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"],
                                          "episodes": 2})["request_id"]
    claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
    rec = synthetic_recording("alice", claim["claim_id"], rid)
    a = client.upload(alice, "alice", claim["claim_id"], rec)
    b = client.upload(alice, "alice", claim["claim_id"], rec)
    assert a["sha"] == b["sha"] and b["duplicate"] is True
    assert site.gateway("stats")["alice"]["accepted"] == 1
    assert site.gateway("request.list")[0]["done"] == 1
