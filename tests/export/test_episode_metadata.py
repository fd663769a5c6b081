"""The `episode` metadata record: plain text now, and the old JSON-quoted recordings still read
(by the gateway's checks, which every other reader shares: `EpisodeMeta.from_strings`) and export plain."""

import io
import json
from dataclasses import asdict, replace

import pytest
from mcap.reader import make_reader

from bus.errors import FleetError
from bus.recording import EpisodeMeta, RecordingWriter, inspect
from fleet.export.foxglove import write_recording
from fleet.testing import synthetic_recording
from tests.export.checks import assert_foxglove_opens
from tests.export.recordings import rich_recording

META = EpisodeMeta(request_id="req-1", claim_id="alice/c1", user="alice", robot="r1", mode="policy",
                   policy_version="learner-control-v1", task="drive to the kitchen", stop_reason="goal_reached",
                   start_goal_m=3.1622776601683795, picked_up=False, steps=20, started_ns=1_800_000_000_000_000_000,
                   ended_ns=1_800_000_002_000_000_000)


class OldMeta(EpisodeMeta):
    """The writer as it was before the plain form: every value JSON-encoded."""

    override: dict[str, str] = {}  # not a field (no @dataclass here): values to write instead

    def to_strings(self) -> dict[str, str]:
        return {**{k: json.dumps(v) for k, v in asdict(self).items()}, **self.override}


def episode_record(data: bytes) -> dict[str, str]:
    (rec,) = [dict(m.metadata) for m in make_reader(io.BytesIO(data)).iter_metadata() if m.name == "episode"]
    return rec


def old_recording(override: dict[str, str] | None = None, **kw) -> bytes:
    """A recording as the old writer wrote it: the same messages, the episode record JSON-quoted."""
    new = synthetic_recording("alice", "alice/c1", "req-1", **kw)
    w = RecordingWriter()
    for _, ch, m in make_reader(io.BytesIO(new)).iter_messages(log_time_order=True):
        if ch.topic != "/episode/end":  # finish() writes it again
            w.add(ch.topic, m.log_time, json.loads(m.data))
    old = OldMeta(**asdict(inspect(new).meta))
    old.override = override or {}
    return w.finish(old)


def test_plain_strings_numbers_and_booleans():
    assert META.to_strings() == {
        "request_id": "req-1", "claim_id": "alice/c1", "user": "alice", "robot": "r1", "mode": "policy",
        "policy_version": "learner-control-v1", "task": "drive to the kitchen", "stop_reason": "goal_reached",
        "start_goal_m": "3.1622776601683795", "picked_up": "false", "steps": "20",
        "started_ns": "1800000000000000000", "ended_ns": "1800000002000000000"}
    assert EpisodeMeta.from_strings(META.to_strings()) == META
    assert replace(META, picked_up=True).to_strings()["picked_up"] == "true"


def test_the_old_quoted_form_still_reads():
    old = OldMeta(**asdict(META)).to_strings()
    assert old["policy_version"] == '"learner-control-v1"' and old["picked_up"] == "false"
    assert EpisodeMeta.from_strings(old) == META
    teleop = replace(META, mode="teleop", policy_version="")
    assert EpisodeMeta.from_strings(OldMeta(**asdict(teleop)).to_strings()) == teleop  # `""` is the empty string


def test_a_plain_value_that_looks_quoted_stays_as_it_is():
    # the form is the record's (every string field quoted, or not), so one quoted task is kept as typed
    quoted_task = replace(META, task='"dock"')
    assert EpisodeMeta.from_strings(quoted_task.to_strings()).task == '"dock"'


@pytest.mark.parametrize(("field", "value"), [("picked_up", "yes"), ("picked_up", "1"), ("steps", "20.0"),
                                              ("steps", "twenty"), ("started_ns", ""), ("start_goal_m", "far")])
def test_malformed_values(field, value):
    with pytest.raises(ValueError, match=field):
        EpisodeMeta.from_strings({**META.to_strings(), field: value})


def test_missing_values():
    d = META.to_strings()
    del d["steps"]
    with pytest.raises(ValueError, match="lacks steps"):
        EpisodeMeta.from_strings(d)


def test_the_gateway_accepts_an_old_recording_and_refuses_by_its_rules():
    old = old_recording(steps=12)
    assert episode_record(old)["user"] == '"alice"'
    insp = inspect(old)
    assert insp.rejection is None and insp.meta.user == "alice" and insp.meta.steps == 12
    assert insp.meta == inspect(synthetic_recording("alice", "alice/c1", "req-1", steps=12)).meta
    assert "closer than" in inspect(old_recording(start_goal_m=1.0)).rejection
    assert "picked up" in inspect(old_recording(picked_up=True)).rejection
    with pytest.raises(FleetError, match="steps must be int"):  # a malformed value: not a recording
        inspect(old_recording(steps=12, override={"steps": "1x"}))


def test_the_export_writes_an_old_recording_plain(tmp_path):
    old = old_recording(steps=12)
    out = tmp_path / "old.mcap"
    write_recording(old, "0" * 64, out)
    with open(out, "rb") as f:
        (rec,) = [dict(m.metadata) for m in make_reader(f).iter_metadata() if m.name == "episode"]
    assert rec == inspect(old).meta.to_strings() and rec["user"] == "alice" and rec["policy_version"] == ""
    assert assert_foxglove_opens(out)["/tf"]


def test_the_export_keeps_a_plain_recording_plain(tmp_path):
    data = rich_recording("bob", "bob/c2", "req-2", steps=5)
    write_recording(data, "1" * 64, tmp_path / "new.mcap")
    with open(tmp_path / "new.mcap", "rb") as f:
        (rec,) = [dict(m.metadata) for m in make_reader(f).iter_metadata() if m.name == "episode"]
    assert rec == episode_record(data) and rec["user"] == "bob" and rec["steps"] == "5"
