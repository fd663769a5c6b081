"""`fleet export recordings` (MCAP) and `fleet export journal`: read back against Foxglove's schemas."""

import io
import json

from mcap.reader import make_reader

from bus.journal import read_events
from bus.recording import CHANNELS
from fleet.cli import main
from fleet.export.foxglove import INFO, WARNING
from tests.export.checks import read_checked, schemas_of


def run(capsys, *argv: str) -> tuple[int, dict]:
    rc = main([*argv, "--json"])
    out = capsys.readouterr().out
    return rc, json.loads(out) if rc == 0 else {}


def test_recordings_as_foxglove_mcap(uploaded, tmp_path, capsys):
    rc, summary = run(capsys, "export", "recordings", "--data", str(uploaded.site.data), "--out", str(tmp_path))
    assert rc == 0 and summary["episodes"] == 4 and not summary["skipped"]
    files = {f["sha"]: tmp_path / f["path"] for f in summary["files"]}
    assert set(files) == set(uploaded.accepted)  # the rejected upload is not exported
    for sha, path in files.items():
        user, name = path.relative_to(tmp_path).parts
        assert name.startswith("r1-") and name.endswith(f"-{sha[:8]}.mcap") and user in ("alice", "bob")
        schemas = schemas_of(path)
        assert schemas.pop("/log") == "foxglove.Log"
        assert schemas == {topic: CHANNELS[topic][0] for topic in schemas}
        assert schemas["/camera/image"] == "foxglove.CompressedImage" and schemas["/pose"] == "foxglove.PoseInFrame"
        got = read_checked(path)
        source = {}
        for _, ch, m in make_reader(io.BytesIO(uploaded.accepted[sha])).iter_messages():
            source.setdefault(ch.topic, []).append(json.loads(m.data))
        logs = got.pop("/log")
        assert got == source  # every message of the recording, unchanged
        assert logs[0]["message"].startswith("episode of request") and logs[-1]["message"].startswith("stopped: ")
        with open(path, "rb") as f:
            meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
        assert meta["export"]["source_sha256"] == sha and "episode" in meta

    story = [m for sha in files for m in read_checked(files[sha])["/log"]]
    lines = [(m["level"], m["message"]) for m in story]
    assert (WARNING, "bumper cf") in lines and (WARNING, "tracking lost; pose from ekf") in lines
    assert any(level == WARNING and text.startswith("stopped: collision after 15 steps") for level, text in lines)
    assert any(level == INFO and text.startswith("stopped: goal_reached after 20 steps") for level, text in lines)


def test_one_users_recordings_over_the_bus(uploaded, tmp_path, capsys):
    rc, summary = run(capsys, "export", "recordings", "--bus", "--user", "bob", "--data", str(uploaded.site.data),
                      "--out", str(tmp_path))
    assert rc == 0 and summary["episodes"] == 1
    (path,) = tmp_path.glob("bob/*.mcap")
    assert read_checked(path)["/controls"]  # the bytes came over fleet/blob/<sha> and check out


def test_journal_as_foxglove_mcap(uploaded, tmp_path, capsys):
    out = tmp_path / "gateway.mcap"
    rc, summary = run(capsys, "export", "journal", "gateway", "--data", str(uploaded.site.data), "--out", str(out))
    events = list(read_events(uploaded.site.data / "gateway" / "journal"))
    assert rc == 0 and summary["events"] == len(events) > 10
    assert schemas_of(out) == {"/gateway": "fleet.Event", "/log": "foxglove.Log"}
    got = read_checked(out)
    assert [e["seq"] for e in got["/gateway"]] == [e.seq for e in events]
    assert [e["type"] for e in got["/gateway"]] == [e.type for e in events]
    assert len(got["/log"]) == len(events)
    rejected = [m for m in got["/log"] if " episode.rejected " in m["message"]]
    assert len(rejected) == 1 and rejected[0]["level"] == WARNING and rejected[0]["name"] == "gateway"
    assert all(m["level"] == INFO for m in got["/log"] if " episode.accepted " in m["message"])
    users = [e for e in got["/gateway"] if e["type"] == "user.added"]
    assert len(users) == 2 and all(set(u["body"]) == {"name"} for u in users)  # no salt, hash or bus key
    assert not any(k in e["body"] for e in got["/gateway"] for k in ("salt", "password_hash", "bus_key"))


def test_journal_of_a_service_without_one(uploaded, tmp_path, capsys):
    assert main(["export", "journal", "nobody", "--data", str(uploaded.site.data), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "no journal under" in err and "gateway" in err
