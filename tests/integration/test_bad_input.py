"""Every kind of malformed payload gets a clear error and changes no state."""

import pytest

from bus import codec, keys
from bus.client import call, upload
from bus.errors import FleetError
from fleet.testing import LocalSite


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """One site for all these cases: none of them may change its state."""
    with LocalSite(tmp_path_factory.mktemp("bad-input") / "site") as s:
        s.alice = s.add_user("alice", "alice-password")
        s.gateway("request.create", {"request_id": "r", "policy": "teleop", "task": "t", "users": ["alice"],
                                     "episodes": 1})
        yield s


def _raw_get(session, key: str, payload: bytes | None):
    for reply in session.get(key, payload=payload, timeout=5):
        if reply.ok is not None:
            return "ok", codec.unpack(reply.ok.payload.to_bytes())
        return "err", codec.unpack(reply.err.payload.to_bytes())
    return "silence", None


def _journal_seq(site: LocalSite) -> int:
    return call(site.admin(), keys.journal("gateway"), retry_s=5)["last_seq"]


CASES = [
    ("undecodable bytes", b"\xc1\xc1\xc1", "undecodable"),
    ("trailing bytes", codec.pack({"command_id": "a", "body": {}}) + b"\x00", "undecodable"),
    ("not a map", codec.pack([1, 2, 3]), "invalid"),
    ("no command id", codec.pack({"body": {"request_id": "r", "robot": "r1"}}), "invalid"),
    ("bad command id", codec.pack({"command_id": "a/b", "body": {"request_id": "r", "robot": "r1"}}), "invalid"),
    ("missing field", codec.pack({"command_id": "c1", "body": {"robot": "r1"}}), "invalid"),
    ("ill-typed field", codec.pack({"command_id": "c2", "body": {"request_id": 5, "robot": "r1"}}), "invalid"),
    ("bad robot name", codec.pack({"command_id": "c3", "body": {"request_id": "r", "robot": "R 1/*"}}), "invalid"),
    ("unknown field", codec.pack({"command_id": "c4", "body": {"request_id": "r", "robot": "r1", "x": 1}}),
     "invalid"),
    ("over-size", codec.pack({"command_id": "c5", "body": {"request_id": "r" * 100_000, "robot": "r1"}}),
     "too_large"),
    ("no payload", None, "invalid"),
]


@pytest.mark.parametrize(("what", "payload", "code"), CASES, ids=[c[0] for c in CASES])
def test_malformed_claim_is_answered_with_an_error(site: LocalSite, what, payload, code):
    alice = site.alice
    before = (_journal_seq(site), site.gateway("status"))
    kind, answer = _raw_get(alice, keys.user_command("alice", "claim"), payload)
    assert kind == "err", (what, answer)
    assert answer["code"] == code, answer
    assert answer["message"]
    if code == "invalid" and what not in ("not a map", "no payload"):
        assert answer["fields"], answer  # the malformed field is named
    assert (_journal_seq(site), site.gateway("status")) == before


def test_unknown_command_and_bad_uploads(site: LocalSite):
    alice = site.alice
    claim = call(alice, keys.user_command("alice", "claim"), {"request_id": "r", "robot": "r1"})
    before = (_journal_seq(site), site.gateway("status"))
    with pytest.raises(FleetError) as e:
        call(alice, keys.user_command("alice", "launch-missiles"), {})
    assert e.value.code == "unknown_command"
    for garbage in (b"x", b"not an mcap file", b"\x89MCAP0\r\n" + b"\x00" * 100):
        with pytest.raises(FleetError) as e:
            upload(alice, "alice", claim["claim_id"], garbage)
        assert e.value.code == "not_a_recording", e.value
    upload_key = keys.user_command("alice", "upload")
    # The old form (recording inside the msgpack body) and a recording in the body are refused.
    with pytest.raises(FleetError) as e:
        call(alice, upload_key, {"claim_id": claim["claim_id"], "recording": b"abc"})
    assert e.value.code == "invalid" and "attachment" in e.value.message
    with pytest.raises(FleetError) as e:
        call(alice, upload_key, {"claim_id": claim["claim_id"], "recording": b"abc"}, bulk=b"abc")
    assert e.value.code == "invalid" and "recording" in e.value.fields
    with pytest.raises(FleetError) as e:
        call(alice, upload_key, {"claim_id": 7}, bulk=b"abc")
    assert e.value.code == "invalid" and "claim_id" in e.value.fields
    with pytest.raises(FleetError) as e:
        upload(alice, "alice", claim["claim_id"], b"\x00" * (65 << 20))
    assert e.value.code == "too_large"
    assert (_journal_seq(site), site.gateway("status")) == before
