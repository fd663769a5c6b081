"""Authentication by the router, confinement by its ACL, ownership checked by the gateway."""

import time

import pytest

from bus import client, codec, keys
from bus.errors import FleetError
from bus.session import BusConfig, open_session
from fleet.testing import LocalSite, synthetic_recording


def test_wrong_password_is_refused_by_the_router(site: LocalSite):
    site.add_user("alice", "alice-password")
    with pytest.raises(FleetError) as e:
        open_session(site.user_config("alice", "not-her-password"))
    assert e.value.code == "bus_unreachable"
    # Said as what it is, not as a router that is not there (and without Zenoh's source paths).
    assert "a router listens there but did not let 'alice' in" in e.value.message and ".rs:" not in e.value.message
    with pytest.raises(FleetError):
        open_session(BusConfig(endpoints=[site.endpoint()], user="mallory", password="guess"))
    with pytest.raises(FleetError):
        open_session(BusConfig(endpoints=[site.endpoint()]))  # no credentials at all
    with pytest.raises(FleetError, match="nothing listens there"):
        open_session(BusConfig(endpoints=["tcp/127.0.0.1:1"], user="alice", password="k"))
    with pytest.raises(FleetError, match="give PROTOCOL/HOST:PORT"):  # at once, even for a service that retries
        open_session(BusConfig(endpoints=["127.0.0.1:7447"], user="alice", password="k"), persistent=True)


def let_in(site: LocalSite, user: str, password: str, expected: bool) -> None:
    """Waits until the router lets `user` in with `password` (or refuses them): it reloads its
    dictionary within a second or two of a change."""
    deadline = time.monotonic() + 15
    while True:
        try:
            open_session(site.user_config(user, password)).close()
            got = True
        except FleetError:
            got = False
        if got == expected:
            return
        assert time.monotonic() < deadline, f"{user} {'still refused' if expected else 'still got in'}"
        time.sleep(0.3)


def test_disabled_user_is_refused_then_enabled_and_a_new_password_replaces_the_old(site: LocalSite):
    site.add_user("alice", "alice-password")
    site.gateway("user.disable", {"name": "alice"})
    let_in(site, "alice", "alice-password", False)
    site.gateway("user.enable", {"name": "alice"})
    let_in(site, "alice", "alice-password", True)
    site.gateway("user.password", {"name": "alice", "password": "alice-new-password"})
    let_in(site, "alice", "alice-password", False)
    let_in(site, "alice", "alice-new-password", True)
    # the journal's published and served events carry no secret of the new password either
    served = client.call(site.admin(), f"{keys.journal('gateway')}?after=0", timeout=5)["events"]
    changed = [e for e in served if e["type"] == "user.password_changed"]
    assert len(changed) == 1 and not {"salt", "password_hash", "bus_key"} & set(changed[0]["body"])


def _upload_one(site: LocalSite, s, user: str, seed: int) -> str:
    body = {"policy": "teleop", "task": "t", "users": [user], "episodes": 1}
    rid = site.gateway("request.create", body)["request_id"]
    claim = client.as_user(s, user, "claim", {"request_id": rid, "robot": "r1"})
    rec = synthetic_recording(user, claim["claim_id"], rid, seed=seed)
    return client.upload(s, user, claim["claim_id"], rec)["sha"]


def test_a_user_cannot_reach_another_users_keys_or_recordings(site: LocalSite):
    alice = site.add_user("alice", "alice-password")
    bob = site.add_user("bob", "bob-password")
    bobs_sha = _upload_one(site, bob, "bob", seed=7)

    # Alice publishes on Bob's keys: Bob hears nothing.
    heard = []
    sub = bob.declare_subscriber(keys.user("bob", "**"), lambda s: heard.append(str(s.key_expr)))
    time.sleep(0.5)
    alice.put(keys.user("bob", "notify", "request"), codec.pack({"fake": True}))
    # Alice listens to everything: she hears only her own space.
    wide = []
    wsub = alice.declare_subscriber(f"{keys.prefix()}/**", lambda s: wide.append(str(s.key_expr)))
    time.sleep(0.5)
    site.gateway("request.create", {"policy": "teleop", "task": "for bob", "users": ["bob"], "episodes": 1})
    time.sleep(1.0)
    assert not any("fake" in h for h in heard) and all("/user/bob/" in h for h in heard)
    assert heard, "bob should hear the notification meant for him"
    assert not any("/user/bob/" in k or "/ev/" in k for k in wide), wide

    # Bob's recording: not through his keys (the router drops it), nor through hers (the gateway refuses).
    with pytest.raises(FleetError) as e:
        client.fetch(alice, keys.user("bob", "recording", bobs_sha), timeout=2)
    assert e.value.code == "unavailable"
    with pytest.raises(FleetError) as e:
        client.fetch(alice, keys.user("alice", "recording", bobs_sha), timeout=2)
    assert e.value.code == "not_found"
    with pytest.raises(FleetError) as e:
        client.fetch(alice, keys.blob(bobs_sha), timeout=2)
    assert e.value.code == "unavailable"
    assert client.as_user(alice, "alice", "episodes") == []
    # Nor can she act as Bob or as a service.
    with pytest.raises(FleetError):
        client.as_user(alice, "bob", "stats", timeout=2)
    with pytest.raises(FleetError):
        client.gateway(alice, "user.list", timeout=2)
    sub.undeclare()
    wsub.undeclare()
