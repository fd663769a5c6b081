"""One real site (router + gateway processes) for the export tests, with a few uploads in it."""

from collections.abc import Iterator
from dataclasses import dataclass, field

import pytest

from bus import client
from bus.blobs import sha256
from fleet.testing import LocalSite, synthetic_recording
from tests.export.recordings import rich_recording


@dataclass
class Uploaded:
    site: LocalSite
    accepted: dict[str, bytes] = field(default_factory=dict)  # sha -> recording
    rejected: list[str] = field(default_factory=list)
    steps: dict[str, int] = field(default_factory=dict)


def _upload(site: LocalSite, session, user: str, rid: str, make) -> dict:
    c = client.as_user(session, user, "claim", {"request_id": rid, "robot": "r1"})
    data = make(c["claim_id"])
    answer = client.upload(session, user, c["claim_id"], data)
    assert answer["sha"] == sha256(data)
    return {**answer, "data": data}


@pytest.fixture(scope="package")
def uploaded(tmp_path_factory) -> Iterator[Uploaded]:
    with LocalSite(tmp_path_factory.mktemp("export") / "site") as site:
        alice, bob = site.add_user("alice", "alice-password"), site.add_user("bob", "bob-password")
        rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["*"], "episodes": 10})[
            "request_id"]
        up = Uploaded(site)
        makers = [
            ("alice", alice, 20, lambda c: rich_recording("alice", c, rid, seed=1, steps=20, bad_frames=(3,),
                                                          lost_at=5, bump_at=7)),
            ("alice", alice, 15, lambda c: rich_recording("alice", c, rid, seed=2, steps=15, stop_reason="collision")),
            ("bob", bob, 12, lambda c: rich_recording("bob", c, rid, seed=3, steps=12, task="dock at the charger",
                                                      size=(120, 160))),
            ("alice", alice, 10, lambda c: synthetic_recording("alice", c, rid, seed=4)),  # random image bytes
            ("bob", bob, 10, lambda c: synthetic_recording("bob", c, rid, seed=5, start_goal_m=1.0)),  # rejected
        ]
        for user, session, steps, make in makers:
            a = _upload(site, session, user, rid, make)
            if a["accepted"]:
                up.accepted[a["sha"]] = a["data"]
                up.steps[a["sha"]] = steps
            else:
                up.rejected.append(a["sha"])
        assert len(up.accepted) == 4 and len(up.rejected) == 1
        yield up
