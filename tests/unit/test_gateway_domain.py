"""The gateway's pure core: decide and apply without a bus, a disk or a clock."""

import copy
from dataclasses import replace

import pytest

from bus.domain import Answer, Command, CommandSpec, Folded, Tick, causation, fold
from bus.envelope import Event
from bus.errors import FleetError
from bus.recording import inspect
from fleet.testing import synthetic_recording
from services.fleet_gateway.domain import DOMAIN, LAPSED_KEEP_S, GatewayState

S = 1_000_000_000
G = DOMAIN


class Harness:
    """Runs commands through decide and the fold the way the shell does, and keeps the events."""

    def __init__(self):
        self.f: Folded[GatewayState] = Folded(G.initial())
        self.events: list[Event] = []
        self.n = 0

    def run(self, name, body, user=None, now=0, command_id=None):
        self.n += 1
        spec = (G.user_commands if user else G.service_commands).get(name, CommandSpec(Tick))
        if name in ("user.add", "user.password"):  # given as the shell's prepare step leaves it
            typed = spec.body(password="", **body)
        else:
            typed = spec.body.parse(body, f"{name} body")
        if name == "upload":
            rec = body["recording"]
            insp = inspect(rec)
            typed = replace(typed, recording=b"", sha=f"{hash(rec) & 0xffff:064x}", size=len(rec), meta=insp.meta,
                            rejection=insp.rejection or "")
        cmd = Command(name, command_id or f"c{self.n}", typed, user, now)
        if causation(cmd) in self.f.answers:
            return self.f.answers[causation(cmd)]
        before = copy.deepcopy(self.f.state)
        decision = G.decide(self.f.state, cmd)
        assert self.f.state == before, "decide changed the state"
        if isinstance(decision, Answer):
            return decision.result
        if not decision:
            return None
        for d in decision:
            e = Event("gateway", self.f.seq + 1, d.type, now, "gateway", causation(cmd), d.body)
            fold(G, [e], self.f)
            self.events.append(e)
        return self.f.answers[causation(cmd)]

    def user(self, name):
        return self.run("user.add", {"name": name, "salt": "00", "password_hash": "h", "bus_key": "k"})


@pytest.fixture
def h():
    h = Harness()
    h.user("alice")
    h.user("bob")
    return h


def req(h, episodes=1, users=("alice",), **kw):
    body = {"request_id": "", "policy": "teleop", "task": "t", "users": list(users), "episodes": episodes,
            "expires_s": 3600.0, "lease_s": 10.0, **kw}
    return h.run("request.create", body)["request_id"]


def test_whole_path_and_replay_equals_live(h):
    rid = req(h, episodes=2)
    c = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", now=S)
    rec = synthetic_recording("alice", c["claim_id"], rid, steps=30)
    res = h.run("upload", {"claim_id": c["claim_id"], "recording": rec}, user="alice", now=2 * S)
    assert res["accepted"] and res["request_status"] == "open"
    c2 = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", now=3 * S)
    rec2 = synthetic_recording("alice", c2["claim_id"], rid, seed=2)
    assert h.run("upload", {"claim_id": c2["claim_id"], "recording": rec2}, user="alice")["request_status"] == "closed"
    st = h.f.state.stats["alice"]
    assert (st.recordings, st.accepted, st.rejected, st.total_s) == (2, 2, 0, pytest.approx(4.0))
    replayed = fold(G, h.events)
    assert replayed.state == h.f.state and replayed.answers == h.f.answers


def test_exclusive_claims(h):
    rid = req(h, users=("alice", "bob"))
    h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice")
    with pytest.raises(FleetError) as e:
        h.run("claim", {"request_id": rid, "robot": "r2"}, user="bob")
    assert e.value.code == "taken"


def test_not_permitted_unknown_and_disabled(h):
    rid = req(h, users=("alice",))
    with pytest.raises(FleetError) as e:
        h.run("claim", {"request_id": rid, "robot": "r"}, user="bob")
    assert e.value.code == "forbidden"
    with pytest.raises(FleetError) as e:
        h.run("claim", {"request_id": "nope", "robot": "r"}, user="alice")
    assert e.value.code == "not_found"
    h.run("user.disable", {"name": "alice"})
    with pytest.raises(FleetError) as e:
        h.run("claim", {"request_id": rid, "robot": "r"}, user="alice")
    assert e.value.code == "forbidden"
    with pytest.raises(FleetError):
        req(h, users=("carol",))
    # enabled again, the same claim goes through; enabling twice is one event
    h.run("user.enable", {"name": "alice"})
    assert h.run("user.enable", {"name": "alice"}) == {"name": "alice", "event": "user.enabled"}
    assert [e.type for e in h.events].count("user.enabled") == 1
    assert h.run("claim", {"request_id": rid, "robot": "r"}, user="alice")["request_id"] == rid
    with pytest.raises(FleetError) as e:
        h.run("user.enable", {"name": "nobody"})
    assert e.value.code == "not_found"


def test_a_new_password_replaces_the_old_keys(h):
    h.run("user.password", {"name": "alice", "salt": "00", "password_hash": "h2", "bus_key": "k2"})
    u = h.f.state.users["alice"]
    assert (u.salt, u.password_hash, u.bus_key) == ("00", "h2", "k2")
    with pytest.raises(FleetError) as e:
        h.run("user.password", {"name": "nobody", "salt": "00", "password_hash": "h", "bus_key": "k"})
    assert e.value.code == "not_found"


def test_lease_expiry_and_request_expiry_by_tick(h):
    rid = req(h, lease_s=10.0, users=("*",))
    c = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", now=0)
    h.run("tick", {}, now=9 * S)
    assert c["claim_id"] in h.f.state.claims
    h.run("renew", {"claim_id": c["claim_id"]}, user="alice", now=9 * S)
    h.run("tick", {}, now=15 * S)
    assert c["claim_id"] in h.f.state.claims
    h.run("tick", {}, now=20 * S)
    assert c["claim_id"] not in h.f.state.claims and h.f.state.requests[rid].free() == 1
    h.run("tick", {}, now=3601 * S)
    assert h.f.state.requests[rid].status == "expired"


def test_a_recording_on_a_lapsed_claim_is_kept_and_fills_a_free_episode(h):
    # A robot killed (or offline) past its lease uploads later, from its outbox: nothing is lost.
    rid = req(h, episodes=2, lease_s=10.0)
    late = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", now=0)
    h.run("tick", {}, now=11 * S)
    assert late["claim_id"] not in h.f.state.claims and h.f.state.requests[rid].free() == 2
    with pytest.raises(FleetError) as e:  # renewing it is too late: the robot stops holding it
        h.run("renew", {"claim_id": late["claim_id"]}, user="alice", now=12 * S)
    assert e.value.code == "no_claim"
    rec = synthetic_recording("alice", late["claim_id"], rid)
    with pytest.raises(FleetError) as e:  # a lapsed claim is still only its owner's
        h.run("upload", {"claim_id": late["claim_id"], "recording": rec}, user="bob", now=12 * S)
    assert e.value.code == "no_claim"
    res = h.run("upload", {"claim_id": late["claim_id"], "recording": rec}, user="alice", now=12 * S)
    assert res["accepted"] and h.f.state.requests[rid].done == 1 and h.f.state.lapsed == {}
    replayed = fold(G, h.events)
    assert replayed.state == h.f.state


def test_a_recording_on_a_lapsed_claim_of_a_full_request_is_kept_as_rejected(h):
    rid = req(h, episodes=1, lease_s=10.0, users=("*",))
    late = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", now=0)
    h.run("tick", {}, now=11 * S)
    c = h.run("claim", {"request_id": rid, "robot": "r2"}, user="bob", now=12 * S)
    h.run("upload", {"claim_id": c["claim_id"], "recording": synthetic_recording("bob", c["claim_id"], rid)},
          user="bob", now=13 * S)
    assert h.f.state.requests[rid].status == "closed"
    rec = synthetic_recording("alice", late["claim_id"], rid)
    res = h.run("upload", {"claim_id": late["claim_id"], "recording": rec}, user="alice", now=14 * S)
    assert not res["accepted"] and res["reason"].startswith("late:") and "no free episode" in res["reason"]
    assert h.f.state.requests[rid].done == 1 and h.f.state.stats["alice"].rejected == 1
    assert res["sha"] in h.f.state.episodes  # stored, and listed with the reason


def test_a_lapsed_claim_is_forgotten_after_a_week(h):
    # the state does not keep, for good, the claim of every robot that never came back
    rid = req(h, episodes=3, lease_s=10.0, users=("*",))
    gone = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", now=0)
    h.run("tick", {}, now=11 * S)
    assert gone["claim_id"] in h.f.state.lapsed
    week = int(LAPSED_KEEP_S) * S
    kept = h.run("claim", {"request_id": rid, "robot": "r2"}, user="bob", now=week)
    h.run("tick", {}, now=week + 11 * S)  # bob's lapses after alice's has been lapsed for over a week
    assert set(h.f.state.lapsed) == {kept["claim_id"]}
    rec = synthetic_recording("alice", gone["claim_id"], rid)
    with pytest.raises(FleetError) as e:
        h.run("upload", {"claim_id": gone["claim_id"], "recording": rec}, user="alice", now=week + 12 * S)
    assert e.value.code == "no_claim" and "7 days" in str(e.value)
    late = synthetic_recording("bob", kept["claim_id"], rid)
    res = h.run("upload", {"claim_id": kept["claim_id"], "recording": late}, user="bob", now=week + 12 * S)
    assert res["sha"] in h.f.state.episodes  # stored (late: the request expired meanwhile)
    assert fold(G, h.events).state == h.f.state


def test_cancel_releases_claims(h):
    rid = req(h)
    c = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice")
    h.run("request.cancel", {"request_id": rid})
    assert h.f.state.claims == {} and h.f.state.requests[rid].status == "cancelled"
    with pytest.raises(FleetError) as e:
        h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice")
    assert e.value.code == "closed"
    rec = synthetic_recording("alice", c["claim_id"], rid)  # driven before the cancel, uploaded after it
    res = h.run("upload", {"claim_id": c["claim_id"], "recording": rec}, user="alice")
    assert not res["accepted"] and "(cancelled) has no free episode" in res["reason"]


def test_a_drained_request_takes_no_claims_but_its_active_ones_upload_or_expire(h):
    rid = req(h, episodes=5, users=("*",))
    done = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", now=0)
    stale = h.run("claim", {"request_id": rid, "robot": "r2"}, user="bob", now=0)
    h.run("request.cancel", {"request_id": rid, "drain": True}, now=S)
    assert h.f.state.requests[rid].status == "cancelled" and len(h.f.state.claims) == 2
    with pytest.raises(FleetError) as e:
        h.run("claim", {"request_id": rid, "robot": "r3"}, user="alice", now=S)
    assert e.value.code == "closed"
    rec = synthetic_recording("alice", done["claim_id"], rid)
    res = h.run("upload", {"claim_id": done["claim_id"], "recording": rec}, user="alice", now=2 * S)
    assert res["accepted"] and h.f.state.requests[rid].status == "cancelled"
    h.run("tick", {}, now=20 * S)  # bob's robot went away: its lease still ends
    assert h.f.state.claims == {} and stale["claim_id"] not in h.f.state.claims


def test_upload_checks_the_recording_against_the_claim(h):
    rid = req(h, users=("alice", "bob"), episodes=2)
    ca = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice")
    cb = h.run("claim", {"request_id": rid, "robot": "r2"}, user="bob")
    # Bob uploads Alice's recording on his claim: rejected, counted, his slot back.
    rec = synthetic_recording("alice", ca["claim_id"], rid)
    res = h.run("upload", {"claim_id": cb["claim_id"], "recording": rec}, user="bob")
    assert not res["accepted"] and "names user 'alice'" in res["reason"]
    assert h.f.state.stats["bob"].rejected == 1
    # Alice cannot upload on Bob's claim at all.
    with pytest.raises(FleetError) as e:
        h.run("upload", {"claim_id": cb["claim_id"], "recording": rec}, user="alice")
    assert e.value.code in ("no_claim",)


def test_duplicate_upload_answers_without_a_second_event(h):
    rid = req(h, episodes=2)
    c = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice")
    rec = synthetic_recording("alice", c["claim_id"], rid)
    h.run("upload", {"claim_id": c["claim_id"], "recording": rec}, user="alice")
    n = len(h.events)
    again = h.run("upload", {"claim_id": c["claim_id"], "recording": rec}, user="alice")
    assert again["duplicate"] and len(h.events) == n


def test_repeated_command_id_gets_the_first_answer_even_after_replay(h):
    rid = req(h, episodes=3, users=("*",))
    first = h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", command_id="same")
    assert h.run("claim", {"request_id": rid, "robot": "r1"}, user="alice", command_id="same") == first
    assert len(h.f.state.claims) == 1
    assert fold(G, h.events).answers["alice/same"] == first
    # Another user's identical command id is another command.
    assert h.run("claim", {"request_id": rid, "robot": "r2"}, user="bob", command_id="same") != first
