"""`fleet import openbot`: the OpenBot app's recordings (tests/importers/sample.py writes two in the
app's layout) converted to fleet recordings, written with --out, and filed as a worker's on a real
site through the request, claim and upload flow; and what is not an OpenBot data set."""

from __future__ import annotations

import base64
import json
import math
import shutil
import zipfile
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from bus import client, keys
from bus.recording import inspect, messages
from contracts.labels import frames_of
from fleet import cli
from fleet.importers import openbot
from fleet.testing import LocalSite
from tests.importers import sample


def run(capsys: pytest.CaptureFixture[str], *argv: str | Path) -> tuple[int, dict, str]:
    """`fleet import openbot ...` as the command line runs it; (exit status, its --json, stderr)."""
    code = cli.main(["import", "openbot", *map(str, argv), "--json"])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if out.strip() else {}), err


def epoch_ns(folder: Path) -> int:
    return int(datetime.strptime(folder.name, "%Y%m%d_%H%M%S").astimezone().timestamp() * 1e9)


def relative_truth(truth: sample.Truth) -> tuple[float, float, float]:
    """Where the robot ended, in the frame it had at its first step (the recording's start)."""
    x0, y0, th0 = truth.pose_at(truth.frame_times[1])
    x1, y1, th1 = truth.pose_at(truth.frame_times[-1])
    c, s = math.cos(th0), math.sin(th0)
    return c * (x1 - x0) + s * (y1 - y0), -s * (x1 - x0) + c * (y1 - y0), th1 - th0


def check_recording(data: bytes, truth: sample.Truth, kind: str, user: str) -> None:
    insp = inspect(data)
    assert insp.rejection is None
    meta = insp.meta
    assert (meta.mode, meta.policy_version, meta.stop_reason, meta.user, meta.picked_up) == (
        "teleop", "", "operator_release", user, False)
    # one step per frame of rgbFrames.txt after the first control (the first frame precedes it)
    steps = truth.frame_times[1:]
    assert meta.steps == len(steps) == 12
    # boot clock -> Unix time: the folder's name is when logging started, the first line of its logs
    offset = epoch_ns(truth.folder) - truth.logging_from_ns
    assert meta.started_ns == steps[0] + offset and meta.ended_ns == steps[-1] + offset
    assert meta.duration_s == pytest.approx((steps[-1] - steps[0]) / 1e9)

    by_topic: dict[str, list[tuple[int, dict]]] = {}
    for topic, t, msg in messages(data):
        by_topic.setdefault(topic, []).append((t, msg))
    assert [t for t, _ in by_topic["/camera/image"]] == [t + offset for t in steps]
    assert [t for t, _ in by_topic["/controls"]] == [t + offset for t in steps]
    # the frames are the app's files, copied as they are
    frames = frames_of(data)
    assert len(frames.rgb) == 12 and frames.rgb[0].shape == ((48, 64, 3) if kind == "preview" else (12, 32, 3))
    first = truth.folder / "images" / f"2_{kind}.jpeg"
    assert base64.b64decode(by_topic["/camera/image"][0][1]["data"]) == first.read_bytes()
    # controls: the app's -255..255 duty over 255, as OpenBot's own trainer reads them
    left, right = truth.ctrl
    assert all(m["left"] == pytest.approx(left / 255) and m["right"] == pytest.approx(right / 255)
               for _, m in by_topic["/controls"])
    # the goal of an imported drive: where the operator drove to, the last pose
    goal = by_topic["/goal"][0][1]["pose"]["position"]
    last = by_topic["/pose"][-1][1]["pose"]["position"]
    assert (goal["x"], goal["y"]) == (last["x"], last["y"])
    x, y, _ = relative_truth(truth)
    assert math.hypot(last["x"] - x, last["y"] - y) < 0.2, (last, (x, y))
    assert meta.start_goal_m == pytest.approx(math.hypot(goal["x"], goal["y"])) and meta.start_goal_m > 2.0


def test_out_writes_one_fleet_recording_per_app_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    root, (modern, first_app) = sample.dataset(tmp_path)
    out = tmp_path / "out"
    code, summary, _ = run(capsys, root, "--out", out, "--user", "alice")
    assert code == 0 and summary["counts"] == {"written": 2}, summary
    files = sorted(out.iterdir())
    assert [f.name for f in files] == ["train_data-my_openbot_1-20240305_141500.mcap",
                                       "train_data-my_openbot_1-20240305_142010.mcap"]
    check_recording(files[0].read_bytes(), modern, "preview", "alice")
    check_recording(files[1].read_bytes(), first_app, "crop", "alice")

    today, first = summary["recordings"]
    assert today["pose_source"] == "wheels+gyro" and first["pose_source"] == "poseLog+wheels"
    assert {"gpsLog.txt", "indicatorLog.txt", "magneticLog.txt"} <= set(today["logs_not_carried"])
    assert today["frames_dropped"] == {"before the first control": 1}

    data = files[0].read_bytes()
    counts = inspect(data).message_counts
    assert counts["/bumper"] == 1 and counts["/odometry"] == 12 and counts["/imu"] == 12
    odometry = [m for _, _, m in messages(data, ["/odometry"])]
    assert {(m["left_rpm"], m["right_rpm"]) for m in odometry} == {(250.0, 250.0)}
    imu = [m for _, _, m in messages(data, ["/imu"])]
    assert np.allclose(imu[0]["accel"], [0, 0, 9.81])  # the phone's reading turned into the robot's frame, z up
    # the first app's vehicleLog: cumulative ticks, rpm from ticks over each report's interval
    old = [m for _, _, m in messages(files[1].read_bytes(), ["/odometry"])]
    assert old and all(m["left_ticks"] <= m["right_ticks"] for m in old) and old[-1]["right_rpm"] > 200


def test_the_apps_zip_converts_as_its_folder(tmp_path: Path):
    folder = sample.modern(tmp_path / "20240305_141500")
    zipped = tmp_path / "zips" / "20240305_141500.zip"
    zipped.parent.mkdir()
    with zipfile.ZipFile(zipped, "w") as z:  # ZipUtil.pack: the folder's contents at the zip's root
        for f in sorted(folder.folder.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(folder.folder).as_posix())
    (src_zip,), _ = openbot.find(zipped)
    (src_dir,), _ = openbot.find(folder.folder)
    filing = openbot.Filing("alice", "openbot", "t")
    assert openbot.mcap(openbot.read(src_zip), filing) == openbot.mcap(openbot.read(src_dir), filing)


def test_a_folder_that_is_no_openbot_data_set_exits_2_and_writes_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    folder = tmp_path / "20240305_141500"
    sample.modern(folder)
    (folder / "sensor_data" / "ctrlLog.txt").unlink()
    out = tmp_path / "out"
    code, summary, err = run(capsys, folder, "--out", out)
    assert code == 2 and summary == {}
    assert "not an OpenBot data set" in err and "sensor_data/ctrlLog.txt" in err and "Traceback" not in err
    assert not out.exists()
    code, _, err = run(capsys, tmp_path / "nothing-here", "--out", out)
    assert code == 2 and "does not exist" in err and not out.exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run(capsys, empty, "--out", out)
    assert code == 2 and "not an OpenBot data set" in err and not out.exists()


def test_a_recording_that_fails_to_convert_is_reported_and_skipped(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    root, (good, bad) = sample.dataset(tmp_path)
    for jpeg in (bad.folder / "images").iterdir():  # every frame cut short, as a phone that died mid-write
        jpeg.write_bytes(jpeg.read_bytes()[:40])
    shutil.rmtree(good.folder / "sensor_data")  # and this one lost its logs
    (good.folder / "sensor_data").mkdir()
    sample.modern(tmp_path / "more" / "20240305_150000")
    shutil.move(tmp_path / "more" / "20240305_150000", root / "train_data" / "20240305_150000")
    out = tmp_path / "out"
    code, summary, _ = run(capsys, root, "--out", out)
    assert code == 1
    status = {r["name"]: (r["status"], r.get("reason", "")) for r in summary["recordings"]}
    assert status["train_data-20240305_150000"] == ("written", "")
    assert status["train_data-my_openbot_1-20240305_142010"][0] == "skipped"
    assert "not a whole JPEG" in status["train_data-my_openbot_1-20240305_142010"][1]
    assert status["train_data-my_openbot_1-20240305_141500"][0] == "skipped"
    assert "lacks sensor_data/ctrlLog.txt" in status["train_data-my_openbot_1-20240305_141500"][1]
    assert [f.name for f in out.iterdir()] == ["train_data-20240305_150000.mcap"]  # no half-written file


def test_filed_as_a_workers_teleop_episodes_on_a_site(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    root, truths = sample.dataset(tmp_path)
    with LocalSite(tmp_path / "site") as site:
        alice = site.add_user("alice", "alice-password")
        pw = tmp_path / "pw"
        pw.write_text("alice-password\n")
        code, summary, err = run(capsys, root, "--data", site.data, "--user", "alice", "--password-file", pw,
                                 "--robot", "openbot-7")
        assert code == 0, (summary, err)
        assert summary["counts"] == {"accepted": 2} and summary["request_status"] == "closed"
        rid = summary["request_id"]
        (req,) = site.gateway("request.list", {})
        assert (req["request_id"], req["policy"], req["users"], req["episodes"], req["done"]) == (
            rid, "teleop", ["alice"], 2, 2)
        episodes = site.gateway("episodes", {"user": "alice"})
        assert len(episodes) == 2 and all(e["accepted"] for e in episodes), episodes
        assert {(e["robot"], e["mode"], e["stop_reason"], e["steps"], e["request_id"]) for e in episodes} == {
            ("openbot-7", "teleop", "operator_release", 12, rid)}
        by_sha = {r["sha"]: r["name"] for r in summary["recordings"]}
        for e in episodes:
            data = client.fetch(alice, keys.user("alice", "recording", e["sha"]))
            truth = truths[sorted(by_sha.values()).index(by_sha[e["sha"]])]
            check_recording(data, truth, "preview" if truth is truths[0] else "crop", "alice")
            assert inspect(data).meta.claim_id and inspect(data).meta.request_id == rid

        # a wrong password: refused before any request is made
        pw.write_text("not-her-password\n")
        code, _, err = run(capsys, root, "--data", site.data, "--user", "alice", "--password-file", pw)
        assert code == 2 and "did not let 'alice' in" in err
        assert len(site.gateway("request.list", {})) == 1


def test_a_drive_shorter_than_the_gateways_2_m_is_written_and_said_to_be_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    short = sample.modern(tmp_path / "20240305_160000", frames=4)  # about 0.8 m
    code, summary, _ = run(capsys, short.folder, "--out", tmp_path / "out")
    (rec,) = summary["recordings"]
    assert code == 0 and rec["status"] == "written" and rec["start_goal_m"] < 2.0
    assert rec["gateway_would_refuse"] == "start and goal closer than 2.0 m"
    cli.main(["import", "openbot", str(short.folder), "--out", str(tmp_path / "out")])
    assert "the gateway would refuse it: start and goal closer than 2.0 m" in capsys.readouterr().out
