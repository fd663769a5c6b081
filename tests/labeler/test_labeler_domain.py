"""The labeler's pure core: labelled and skipped episodes, the gateway seq followed, data sets."""

import pytest

from bus.domain import Answer, Command, fold
from bus.envelope import Event
from bus.errors import FleetError
from services.labeler.domain import DOMAIN

D = DOMAIN


def sha(i: int) -> str:
    return f"{i:064x}"


def run(events: list[Event], name: str, body: dict, now: int = 1):
    f = fold(D, events)
    typed = D.service_commands[name].body.parse(body, name)
    decision = D.decide(f.state, Command(name, f"c{len(events)}", typed, None, now))
    if isinstance(decision, Answer):
        return decision.result, events
    new = [Event("labeler", f.seq + i + 1, d.type, now, "labeler", f"c{len(events)}", d.body)
           for i, d in enumerate(decision)]
    return fold(D, events + new).answers[f"c{len(events)}"], events + new


def labeled(i: int, user: str = "alice", seq: int | None = None, frames: int = 10) -> dict:
    return {"sha": sha(i), "user": user, "robot": "r1", "request_id": "q", "gateway_seq": seq or i,
            "labels": sha(1000 + i), "frames": frames, "depth": "recorded", "floor_fraction": 0.5,
            "boundary_mean": 40.0}


def test_label_once_and_follow_the_gateway_seq():
    a, evs = run([], "label.record", labeled(1, seq=4))
    assert a["status"] == "labeled" and a["frames"] == 10
    again, evs2 = run(evs, "label.record", labeled(1, seq=4))
    assert again == a and evs2 == evs  # no second event
    a, evs = run(evs, "label.skip", {k: v for k, v in labeled(2, seq=9).items() if k in
                                     ("sha", "user", "robot", "request_id", "gateway_seq")} | {"reason": "no depth"})
    assert a["status"] == "skipped" and a["reason"] == "no depth"
    st, _ = run(evs, "status", {})
    assert st == {"gateway_seq": 9, "labeled": 1, "skipped": 1, "frames": 10, "datasets": 0}


def test_datasets_freeze_the_labelled_episodes():
    evs: list[Event] = []
    with pytest.raises(FleetError) as e:
        run(evs, "dataset.create", {"name": "", "users": [], "note": ""})
    assert e.value.code == "empty"
    for i, u in enumerate(["alice", "bob", "alice"], start=1):
        _, evs = run(evs, "label.record", labeled(i, u, frames=i))
    ds, evs = run(evs, "dataset.create", {"name": "", "users": ["alice"], "note": "first"})
    assert ds["name"] == "labels-v1" and ds["episodes"] == 2 and ds["frames"] == 4 and ds["users"] == ["alice"]
    _, evs = run(evs, "label.record", labeled(4, "bob", frames=7))
    listed, _ = run(evs, "datasets", {})
    assert [(d["name"], d["episodes"], d["frames"]) for d in listed] == [("all", 4, 13), ("labels-v1", 2, 4)]
    shown, _ = run(evs, "dataset.show", {"name": "labels-v1"})
    assert [i["recording"] for i in shown["items"]] == [sha(1), sha(3)]
    assert [i["labels"] for i in shown["items"]] == [sha(1001), sha(1003)]
    with pytest.raises(FleetError) as e:
        run(evs, "dataset.create", {"name": "labels-v1", "users": [], "note": ""})
    assert e.value.code == "exists"
    with pytest.raises(FleetError) as e:
        run(evs, "dataset.show", {"name": "nope"})
    assert e.value.code == "not_found"
