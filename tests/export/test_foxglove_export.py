"""`fleet export recordings` (MCAP) and `fleet export journal`: read back against Foxglove's schemas."""

import io
import json
import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bus.journal import read_events
from bus.recording import CHANNELS, EpisodeMeta
from fleet.cli import main
from fleet.export.foxglove import INFO, WARNING
from sim.robot.openbot import BODY
from tests.export.checks import assert_foxglove_opens, read_checked, schemas_of

# journals every service wrote (tests/fixtures/journals/make_old_journals.py), the events of each stream
FIXTURE_JOURNALS = Path(__file__).parents[1] / "fixtures" / "journals"


def run(capsys, *argv: str) -> tuple[int, dict]:
    rc = main([*argv, "--json"])
    out = capsys.readouterr().out
    return rc, json.loads(out) if rc == 0 else {}


def frame_tree(tf: list[dict]) -> dict[str, str]:
    """child -> parent over a file's transforms; a frame has one parent (as Foxglove requires)."""
    tree: dict[str, str] = {}
    for t in tf:
        assert tree.setdefault(t["child_frame_id"], t["parent_frame_id"]) == t["parent_frame_id"]
    return tree


def root_of(frame: str, tree: dict[str, str]) -> str:
    seen = {frame}
    while frame in tree:
        frame = tree[frame]
        assert frame not in seen, f"a cycle through {frame}"
        seen.add(frame)
    return frame


def ns(m: dict) -> int:
    return m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"]


def check_transforms(got: dict[str, list[dict]], tf: list[dict]) -> None:
    """The `/tf` of an exported recording against its `/pose`, `/goal` and camera frames."""
    def as_pose(t: dict) -> dict:
        return {"timestamp": t["timestamp"], "frame_id": t["parent_frame_id"],
                "pose": {"position": t["translation"], "orientation": t["rotation"]}}
    by_child: dict[str, list[dict]] = {}
    for t in tf:
        by_child.setdefault(t["child_frame_id"], []).append(t)
    assert set(by_child) == {"base_link", "goal", "camera"}
    poses, goals = got["/pose"], got["/goal"]
    assert [as_pose(t) for t in by_child["base_link"]] == poses  # one per pose, the same numbers
    # the goal: each /goal message, then the latest one again with every pose (it survives a seek)
    assert all(any(as_pose(t) == g for t in by_child["goal"]) for g in goals)
    for t in by_child["goal"]:
        latest = [g for g in goals if ns(g) <= ns(t)][-1]
        assert as_pose(t)["pose"] == latest["pose"] and t["parent_frame_id"] == latest["frame_id"]
    assert len(by_child["goal"]) == len(goals) + sum(ns(p) >= ns(goals[0]) for p in poses)
    # the camera: fixed, from the robot model; at the first message time, then with every pose
    first = min(ns(m) for ms in got.values() for m in ms)
    mounts = by_child["camera"]
    assert [ns(t) for t in mounts] == [first] + [ns(p) for p in poses]
    for mount in mounts:
        assert mount["parent_frame_id"] == "base_link"
        assert tuple(mount["translation"].values()) == BODY.camera_pos
        # the optical frame of a level camera (BODY's pitch is 0): +z forward, +x right (-y), +y down (-z)
        assert BODY.camera_pitch == 0 and mount["rotation"] == {"x": -0.5, "y": 0.5, "z": -0.5, "w": 0.5}
    tree = frame_tree(tf)
    images = got["/camera/image"] + got.get("/camera/depth", [])
    assert images and {m["frame_id"] for m in images} == {"camera"}
    assert min(ns(m) for m in images) >= first  # the camera is placed before its first image
    assert {root_of(f, tree) for f in ("camera", "base_link", "goal")} == {"start"}
    assert {m["frame_id"] for m in poses + goals} == {"start"}


def test_recordings_as_foxglove_mcap(uploaded, tmp_path, capsys):
    rc, summary = run(capsys, "export", "recordings", "--data", str(uploaded.site.data), "--out", str(tmp_path))
    assert rc == 0 and summary["episodes"] == 4 and not summary["skipped"]
    files = {f["sha"]: tmp_path / f["path"] for f in summary["files"]}
    assert set(files) == set(uploaded.accepted)  # the rejected upload is not exported
    for sha, path in files.items():
        user, name = path.relative_to(tmp_path).parts
        assert name.startswith("r1-") and name.endswith(f"-{sha[:8]}.mcap") and user in ("alice", "bob")
        schemas = schemas_of(path)
        assert schemas.pop("/log") == "foxglove.Log" and schemas.pop("/tf") == "foxglove.FrameTransform"
        assert schemas == {topic: CHANNELS[topic][0] for topic in schemas}
        assert schemas["/camera/image"] == "foxglove.CompressedImage" and schemas["/pose"] == "foxglove.PoseInFrame"
        got = assert_foxglove_opens(path)
        source = {}
        for _, ch, m in make_reader(io.BytesIO(uploaded.accepted[sha])).iter_messages():
            source.setdefault(ch.topic, []).append(json.loads(m.data))
        logs, tf = got.pop("/log"), got.pop("/tf")
        assert got == source  # every message of the recording, unchanged
        check_transforms(got, tf)
        assert logs[0]["message"].startswith("episode of request") and logs[-1]["message"].startswith("stopped: ")
        with open(path, "rb") as f:
            meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
        assert meta["export"]["source_sha256"] == sha
        episode = meta["episode"]  # plain text, as Foxglove's metadata view shows it
        assert episode["user"] == user and episode["mode"] == "teleop" and episode["policy_version"] == ""
        assert episode["picked_up"] == "false" and episode["steps"] == str(uploaded.steps[sha])
        assert not any(v.startswith('"') for v in episode.values())
        assert EpisodeMeta.from_strings(episode).start_goal_m == float(episode["start_goal_m"]) > 2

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
    got = assert_foxglove_opens(out)  # every event and log line valid against its channel's schema
    assert [e["seq"] for e in got["/gateway"]] == [e.seq for e in events]
    assert [e["type"] for e in got["/gateway"]] == [e.type for e in events]
    assert len(got["/log"]) == len(events)
    rejected = [m for m in got["/log"] if " episode.rejected " in m["message"]]
    assert len(rejected) == 1 and rejected[0]["level"] == WARNING and rejected[0]["name"] == "gateway"
    assert all(m["level"] == INFO for m in got["/log"] if " episode.accepted " in m["message"])
    users = [e for e in got["/gateway"] if e["type"] == "user.added"]
    assert len(users) == 2 and all(set(u["body"]) == {"name"} for u in users)  # no salt, hash or bus key
    assert not any(k in e["body"] for e in got["/gateway"] for k in ("salt", "password_hash", "bus_key"))


@pytest.mark.parametrize("service", ["gateway", "labeler", "learner", "registry"])
def test_every_services_journal_opens_in_foxglove(service, tmp_path, capsys):
    """The one command docs/export.md gives, on each service's journal: a file Foxglove opens."""
    data = tmp_path / "data"
    shutil.copytree(FIXTURE_JOURNALS / service, data / service / "journal")
    out = tmp_path / f"{service}.mcap"
    rc, summary = run(capsys, "export", "journal", service, "--data", str(data), "--out", str(out))
    events = list(read_events(data / service / "journal"))
    assert rc == 0 and summary["events"] == len(events) > 0
    assert schemas_of(out) == {f"/{service}": "fleet.Event", "/log": "foxglove.Log"}
    got = assert_foxglove_opens(out)
    assert [e["seq"] for e in got[f"/{service}"]] == [e.seq for e in events] and len(got["/log"]) == len(events)


def test_journal_of_a_service_without_one(uploaded, tmp_path, capsys):
    assert main(["export", "journal", "nobody", "--data", str(uploaded.site.data), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "no journal under" in err and "gateway" in err
