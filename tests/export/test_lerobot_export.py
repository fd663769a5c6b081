"""`fleet export recordings --format lerobot`: the data set read back as LeRobot v3.0 reads it."""

import json
import math

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fleet.cli import main
from fleet.export.lerobot import QUANTILES, VIDEO_KEY
from tests.export.recordings import shade

STATS = {"min", "max", "mean", "std", "count", *QUANTILES}


@pytest.fixture(scope="module")
def dataset(uploaded, tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot") / "ds"
    assert main(["export", "recordings", "--format", "lerobot", "--data", str(uploaded.site.data),
                 "--out", str(root), "--json"]) == 0
    return root


def test_info_and_totals(dataset, uploaded, capsys):
    info = json.loads((dataset / "meta" / "info.json").read_text())
    rich = {sha: n for sha, n in uploaded.steps.items() if n != 10}  # the synthetic one has no real images
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10 and info["robot_type"] == "openbot"
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(rich.values()) and info["total_tasks"] == 2
    assert info["splits"] == {"train": "0:3"} and info["chunks_size"] == 1000
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    assert set(f) == {"observation.state", "action", VIDEO_KEY, "timestamp", "frame_index", "episode_index", "index",
                      "task_index"}
    assert f["observation.state"]["shape"] == [5] and f["action"] == {"dtype": "float32", "shape": [2],
                                                                       "names": ["left", "right"]}
    assert f[VIDEO_KEY]["dtype"] == "video" and f[VIDEO_KEY]["shape"] == [90, 160, 3]
    assert f[VIDEO_KEY]["info"]["video.codec"] == "av1" and f[VIDEO_KEY]["info"]["video.fps"] == 10
    assert all(f[k] == {"dtype": "int64", "shape": [1], "names": None}
               for k in ("frame_index", "episode_index", "index", "task_index"))


def test_frames_episodes_and_tasks(dataset, uploaded):
    data = pq.read_table(dataset / "data" / "chunk-000" / "file-000.parquet")
    eps = pq.read_table(dataset / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    tasks = pq.read_table(dataset / "meta" / "tasks.parquet")
    assert set(data.column_names) == {"observation.state", "action", "timestamp", "frame_index", "episode_index",
                                      "index", "task_index"}
    assert data.schema.field("observation.state").type == pa.list_(pa.float32(), 5)
    assert data.schema.field("action").type == pa.list_(pa.float32(), 2)
    assert data.schema.field("timestamp").type == pa.float32()
    d = {k: np.array(data.column(k).to_pylist()) for k in data.column_names}
    assert list(d["index"]) == list(range(data.num_rows))
    # pandas restores the task text as the index (LeRobot looks tasks up by it)
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    task_of = dict(zip(tasks.column("task_index").to_pylist(), tasks.column("__index_level_0__").to_pylist(),
                       strict=True))
    assert sorted(task_of.values()) == ["dock at the charger", "drive to the kitchen"]

    assert [e["episode_index"] for e in eps] == [0, 1, 2] and eps[-1]["dataset_to_index"] == data.num_rows
    assert {e["openbot/sha256"] for e in eps} == {s for s, n in uploaded.steps.items() if n != 10}
    for e in eps:
        lo, hi = e["dataset_from_index"], e["dataset_to_index"]
        assert hi - lo == e["length"] == uploaded.steps[e["openbot/sha256"]]
        assert (d["episode_index"][lo:hi] == e["episode_index"]).all()
        assert list(d["frame_index"][lo:hi]) == list(range(e["length"]))
        assert np.allclose(d["timestamp"][lo:hi], np.arange(e["length"]) / 10)
        assert {task_of[t] for t in d["task_index"][lo:hi]} == set(e["tasks"])
        assert e["data/chunk_index"] == e["data/file_index"] == 0
        assert e[f"videos/{VIDEO_KEY}/from_timestamp"] == pytest.approx(lo / 10)
        assert e[f"videos/{VIDEO_KEY}/to_timestamp"] == pytest.approx(hi / 10)
        assert {f"stats/{VIDEO_KEY}/{s}" for s in STATS} <= set(e)
        assert np.array(e[f"stats/{VIDEO_KEY}/mean"]).shape == (3, 1, 1)
        state, action = np.stack(d["observation.state"][lo:hi]), np.stack(d["action"][lo:hi])
        assert state[0, 3] == pytest.approx(math.hypot(3.0, 1.0), abs=1e-5)  # distance to the goal at the start
        assert action[:, 0] == pytest.approx(0.5 + 0.01 * np.arange(e["length"]), abs=1e-6)
        assert e["stats/action/mean"] == pytest.approx(action.mean(axis=0).tolist(), abs=1e-6)


def test_stats(dataset):
    stats = json.loads((dataset / "meta" / "stats.json").read_text())
    data = pq.read_table(dataset / "data" / "chunk-000" / "file-000.parquet")
    assert set(stats) == {"observation.state", "action", VIDEO_KEY, "timestamp", "frame_index", "episode_index",
                          "index", "task_index"}
    assert all(set(s) == STATS for s in stats.values())
    state = np.array(data.column("observation.state").to_pylist())
    assert stats["observation.state"]["mean"] == pytest.approx(state.mean(axis=0).tolist(), abs=1e-5)
    assert stats["observation.state"]["std"] == pytest.approx(state.std(axis=0).tolist(), abs=1e-5)
    assert stats["observation.state"]["min"] == pytest.approx(state.min(axis=0).tolist())
    assert stats["index"]["count"] == [data.num_rows] and stats["index"]["max"] == [data.num_rows - 1]
    assert np.array(stats[VIDEO_KEY]["max"]).shape == (3, 1, 1) and max(np.ravel(stats[VIDEO_KEY]["max"])) <= 1


def test_video_frames_follow_the_data(dataset):
    path = dataset / "videos" / VIDEO_KEY / "chunk-000" / "file-000.mp4"
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    eps = pq.read_table(dataset / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert len(frames) == eps[-1]["dataset_to_index"] and frames[0].shape == (90, 160, 3)
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(10)
    for e in eps:
        lo = e["dataset_from_index"]
        for k in range(e["length"]):
            # control step k sees camera frame k - 1 (the camera lags 30 ms); step 0 sees the first one;
            # the first episode's camera frame 3 does not decode, so step 4 still shows frame 2
            cam = max(0, k - 1)
            if e["episode_index"] == 0 and cam == 3:
                cam = 2
            assert abs(float(frames[lo + k].mean()) - shade(cam)) < 4, (e["episode_index"], k)


def test_skips_episodes_without_images_and_refuses_a_used_folder(uploaded, dataset, tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["export", "recordings", "--format", "lerobot", "--user", "alice", "--data", str(uploaded.site.data),
                 "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 2 and len(summary["skipped"]) == 1
    assert "none of its 10 camera frames decodes" in summary["skipped"][0]["reason"]
    assert main(["export", "recordings", "--format", "lerobot", "--data", str(uploaded.site.data),
                 "--out", str(out)]) == 2
    assert "is not empty" in capsys.readouterr().err


def test_tasks_as_lerobot_reads_them_with_pandas(dataset):
    import pandas as pd  # a test dependency: LeRobot reads tasks.parquet with pandas
    tasks = pd.read_parquet(dataset / "meta" / "tasks.parquet")
    assert int(tasks.loc["dock at the charger"].task_index) in (0, 1)
    assert sorted(tasks.iloc[i].name for i in range(len(tasks))) == ["dock at the charger", "drive to the kitchen"]
