"""Recordings as a LeRobot v3.0 data set (what `lerobot.datasets.LeRobotDataset` loads).

Layout, as LeRobot v3.0 writes it (lerobot/datasets/utils.py, lerobot_dataset.py, 0.4.x):

    meta/info.json                      codebase_version, fps, features, totals, path templates
    meta/stats.json                     per feature: min, max, mean, std, count, q01..q99
    meta/tasks.parquet                  task text (the pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: its rows, video span, stats
    data/chunk-000/file-000.parquet     one row per frame: state, action, timestamp, indices
    videos/observation.images.front/chunk-000/file-000.mp4   the camera, AV1 (LeRobot's default codec)

One frame per control step (the recording's 10 Hz): each `/controls` message is a frame; the camera
image, pose and goal of a frame are the latest ones at or before its time (the first ones for a frame
that precedes them). Episodes are appended to one video file and one data file until those reach
LeRobot's size limits, then the next file starts, as LeRobot does.
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader

from bus.errors import FleetError
from bus.recording import EpisodeMeta

CODEBASE_VERSION = "v3.0"
FPS = 10
ROBOT_TYPE = "openbot"
VIDEO_KEY = "observation.images.front"
STATE_NAMES = ["x", "y", "theta", "goal_distance", "goal_angle"]  # start frame, metres and radians
ACTION_NAMES = ["left", "right"]  # wheel commands, -1..1
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
# LeRobot's encoder settings (encode_video_frames): AV1 by SVT-AV1, a key frame every 2 frames, CRF 30.
VIDEO_CODEC, PIX_FMT, GOP, CRF = "libsvtav1", "yuv420p", 2, 30
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


class SkipEpisode(Exception):
    """An accepted recording this format cannot hold (for example no decodable camera frame)."""


def features(height: int, width: int) -> dict[str, dict[str, Any]]:
    return {
        "observation.state": {"dtype": "float32", "shape": [len(STATE_NAMES)], "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": [len(ACTION_NAMES)], "names": ACTION_NAMES},
        VIDEO_KEY: {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
                    "info": {"video.height": height, "video.width": width, "video.codec": "av1",
                             "video.pix_fmt": PIX_FMT, "video.is_depth_map": False, "video.fps": FPS,
                             "video.channels": 3, "has_audio": False}},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


# ---- one recording as frames -------------------------------------------------------------------

@dataclass
class EpisodeFrames:
    meta: EpisodeMeta
    state: np.ndarray  # (n, 5) float32
    action: np.ndarray  # (n, 2) float32
    images: list[bytes]  # the encoded camera frames, in time order
    image_of_frame: np.ndarray  # (n,) index into images


def _latest(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index of the latest sample at or before each time; the first sample where none is earlier."""
    return np.clip(np.searchsorted(times, at, side="right") - 1, 0, None)


def _yaw(q: dict[str, float]) -> float:
    return 2.0 * math.atan2(q.get("z", 0.0), q.get("w", 1.0))  # planar poses: rotation about z only


def read_episode(data: bytes) -> EpisodeFrames:
    reader = make_reader(io.BytesIO(data))
    meta = next((EpisodeMeta.from_strings(dict(m.metadata)) for m in reader.iter_metadata() if m.name == "episode"),
                None)
    if meta is None:
        raise SkipEpisode("the recording has no `episode` metadata")
    streams: dict[str, list[tuple[int, dict[str, Any]]]] = {t: [] for t in
                                                            ("/controls", "/pose", "/goal", "/camera/image")}
    for _, ch, m in reader.iter_messages(topics=list(streams), log_time_order=True):
        streams[ch.topic].append((m.log_time, json.loads(m.data)))
    missing = [t for t, v in streams.items() if not v]
    if missing:
        raise SkipEpisode(f"the recording has no {', '.join(missing)} messages")

    t = np.array([x[0] for x in streams["/controls"]], dtype=np.int64)
    action = np.array([[c["left"], c["right"]] for _, c in streams["/controls"]], dtype=np.float32)
    poses = streams["/pose"]
    p = [poses[i][1]["pose"] for i in _latest(np.array([x[0] for x in poses]), t)]
    goals = streams["/goal"]
    g = [goals[i][1]["pose"]["position"] for i in _latest(np.array([x[0] for x in goals]), t)]
    x = np.array([q["position"]["x"] for q in p])
    y = np.array([q["position"]["y"] for q in p])
    theta = np.array([_yaw(q["orientation"]) for q in p])
    dx, dy = np.array([q["x"] for q in g]) - x, np.array([q["y"] for q in g]) - y
    bearing = np.arctan2(dy, dx) - theta
    goal_angle = np.arctan2(np.sin(bearing), np.cos(bearing))  # wrapped to -pi..pi
    state = np.stack([x, y, theta, np.hypot(dx, dy), goal_angle], axis=1).astype(np.float32)

    cam = streams["/camera/image"]
    images = [base64.b64decode(c["data"]) for _, c in cam]
    return EpisodeFrames(meta, state, action, images, _latest(np.array([c[0] for c in cam]), t))


class _Camera:
    """Decodes camera frames on demand; a frame that does not decode shows the last one that did."""

    def __init__(self, images: list[bytes], shape: tuple[int, int] | None):
        self.images = images
        self.last: np.ndarray | None = None
        self.last_index = -1
        self.undecodable = 0
        first = next((img for img in map(self._decode, images) if img is not None), None)
        if first is None:
            raise SkipEpisode(f"none of its {len(images)} camera frames decodes as an image")
        self.shape = shape or first.shape[:2]
        self.last = self._fit(first)

    @staticmethod
    def _decode(jpeg: bytes) -> np.ndarray | None:
        bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _fit(self, rgb: np.ndarray) -> np.ndarray:
        # LeRobot needs one shape per camera; a recording at another size is scaled to the first's.
        h, w = self.shape
        return rgb if rgb.shape[:2] == (h, w) else cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)

    def frame(self, i: int) -> np.ndarray:
        if i != self.last_index:
            rgb = self._decode(self.images[i])
            if rgb is None:
                self.undecodable += 1
            else:
                self.last = self._fit(rgb)
            self.last_index = i
        assert self.last is not None
        return self.last


# ---- statistics (as lerobot.datasets.compute_stats) --------------------------------------------

def _stats(arr: np.ndarray, axis: int | tuple[int, ...], keepdims: bool) -> dict[str, np.ndarray]:
    out = {"min": arr.min(axis=axis, keepdims=keepdims), "max": arr.max(axis=axis, keepdims=keepdims),
           "mean": arr.mean(axis=axis, keepdims=keepdims), "std": arr.std(axis=axis, keepdims=keepdims),
           "count": np.array([arr.shape[0]])}
    for k, q in QUANTILES.items():
        out[k] = np.quantile(arr, q, axis=axis, keepdims=keepdims)
    return out


def stat_samples(n: int) -> np.ndarray:
    """The frames of an n-frame episode that image stats use (LeRobot's sample_indices)."""
    k = max(min(100, n), min(int(n ** 0.75), 10_000))
    return np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))


def _image_stats(frames: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Per channel, in 0..1, shape (3, 1, 1), over the sampled frames (see stat_samples)."""
    h, w = frames[0].shape[:2]
    step = int(max(h, w) / 150) if max(h, w) >= 300 else 1  # LeRobot's auto_downsample_height_width
    arr = np.stack([f[::step, ::step].transpose(2, 0, 1) for f in frames]).astype(np.float32)  # (k, 3, h, w)
    s = _stats(arr, (0, 2, 3), True)
    return {name: v if name == "count" else np.squeeze(v / 255.0, axis=0) for name, v in s.items()}


def aggregate(stats: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Combines per-episode stats of one feature: exact min/max/mean/std, count-weighted quantiles."""
    counts = np.stack([s["count"] for s in stats]).astype(np.float64)
    total = counts.sum(axis=0)
    means = np.stack([s["mean"] for s in stats])
    w = counts.reshape(counts.shape + (1,) * (means.ndim - counts.ndim))
    mean = (means * w).sum(axis=0) / total
    var = ((np.stack([s["std"] for s in stats]) ** 2 + (means - mean) ** 2) * w).sum(axis=0) / total
    out = {"min": np.min(np.stack([s["min"] for s in stats]), axis=0),
           "max": np.max(np.stack([s["max"] for s in stats]), axis=0),
           "mean": mean, "std": np.sqrt(var), "count": total.astype(np.int64)}
    for k in QUANTILES:
        out[k] = (np.stack([s[k] for s in stats]) * w).sum(axis=0) / total
    return out


# ---- the data set ------------------------------------------------------------------------------

def _roll(chunk: int, file: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


class _VideoFile:
    def __init__(self, path: Path, height: int, width: int):
        # SVT-AV1 prints its banner to stderr unless told otherwise; keep errors only.
        os.environ.setdefault("SVT_LOG", "1")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(VIDEO_CODEC, rate=FPS, options={"g": str(GOP), "crf": str(CRF)})
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, PIX_FMT
        self.frames = 0
        self.bytes = 0  # of the packets so far (the file is written lazily, so its size lags)

    def add(self, rgb: np.ndarray) -> None:
        frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
        frame.pts = self.frames  # frame k is shown at k / fps, as the data's timestamps say
        packets = self.stream.encode(frame)
        self.bytes += sum(p.size for p in packets)
        self.container.mux(packets)
        self.frames += 1

    def close(self) -> None:
        self.container.mux(self.stream.encode(None))
        self.container.close()


class LeRobotWriter:
    """Builds the data set episode by episode (`add`), then writes its metadata (`finish`)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            raise FleetError("exists", f"{self.root} is not empty; export a data set into a new folder")
        self.root.mkdir(parents=True, exist_ok=True)
        self.shape: tuple[int, int] | None = None
        self.tasks: dict[str, int] = {}
        self.episodes: list[dict[str, Any]] = []
        self.stats: list[dict[str, dict[str, np.ndarray]]] = []
        self.frames = 0
        self.undecodable = 0
        self.data_at = (0, 0)
        self.data_rows: list[pa.Table] = []
        self.data_first = 0  # dataset index of the current data file's first row
        self.video_at = (0, 0)
        self.video: _VideoFile | None = None

    def add(self, ep: dict[str, Any], data: bytes) -> int:
        """Appends one accepted episode (its gateway record and recording); returns its frame count."""
        frames = read_episode(data)
        camera = _Camera(frames.images, self.shape)
        self.shape = camera.shape
        meta, n = frames.meta, len(frames.action)
        index = len(self.episodes)
        task_index = self.tasks.setdefault(meta.task, len(self.tasks))
        if self.video is None:
            self.video = _VideoFile(self.root / VIDEO_PATH.format(video_key=VIDEO_KEY, chunk_index=self.video_at[0],
                                                                  file_index=self.video_at[1]), *self.shape)
        video_from = self.video.frames / FPS
        sampled = set(stat_samples(n).tolist())
        images = []  # only the frames the image stats sample, not the whole episode
        for k, i in enumerate(frames.image_of_frame):
            rgb = camera.frame(int(i))
            self.video.add(rgb)
            if k in sampled:
                images.append(rgb)
        self.undecodable += camera.undecodable

        columns = {
            "observation.state": frames.state, "action": frames.action,
            "timestamp": (np.arange(n) / FPS).astype(np.float32), "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, index, np.int64),
            "index": np.arange(self.frames, self.frames + n, dtype=np.int64),
            "task_index": np.full(n, task_index, np.int64),
        }
        self.data_rows.append(pa.table({k: _arrow(v) for k, v in columns.items()}))
        ep_stats = {k: _stats(v, 0, v.ndim == 1) for k, v in columns.items()}
        ep_stats[VIDEO_KEY] = _image_stats(images)
        self.stats.append(ep_stats)
        row: dict[str, Any] = {
            "episode_index": index, "tasks": [meta.task], "length": n,
            "data/chunk_index": self.data_at[0], "data/file_index": self.data_at[1],
            "dataset_from_index": self.frames, "dataset_to_index": self.frames + n,
            f"videos/{VIDEO_KEY}/chunk_index": self.video_at[0], f"videos/{VIDEO_KEY}/file_index": self.video_at[1],
            f"videos/{VIDEO_KEY}/from_timestamp": video_from, f"videos/{VIDEO_KEY}/to_timestamp": video_from + n / FPS,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
            # where it came from, for people; LeRobot ignores columns it does not know
            "openbot/sha256": ep["sha"], "openbot/user": meta.user, "openbot/robot": meta.robot,
            "openbot/request_id": meta.request_id, "openbot/mode": meta.mode,
            "openbot/policy_version": meta.policy_version, "openbot/stop_reason": meta.stop_reason,
        }
        for feature, s in ep_stats.items():
            for name, v in s.items():
                row[f"stats/{feature}/{name}"] = v.tolist()
        self.episodes.append(row)
        self.frames += n
        self._roll_files()
        return n

    def _roll_files(self) -> None:
        """Starts new data and video files once the current ones reach LeRobot's size limits."""
        if sum(t.nbytes for t in self.data_rows) >= DATA_FILES_SIZE_IN_MB << 20:
            self._write_data()
            self.data_at = _roll(*self.data_at)
        if self.video is not None and self.video.bytes >= VIDEO_FILES_SIZE_IN_MB << 20:
            self.video.close()
            self.video = None
            self.video_at = _roll(*self.video_at)

    def _write_data(self) -> None:
        if self.data_rows:
            path = self.root / DATA_PATH.format(chunk_index=self.data_at[0], file_index=self.data_at[1])
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.concat_tables(self.data_rows), path)
            self.data_rows = []

    def finish(self) -> dict[str, Any]:
        if not self.episodes:
            shutil.rmtree(self.root / "videos", ignore_errors=True)
            raise FleetError("not_found", "no episode could be exported: there are no accepted episodes with "
                             "camera frames (see the skipped list)")
        self._write_data()
        if self.video is not None:
            self.video.close()
            self.video = None
        meta = self.root / "meta"
        path = self.root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(self.episodes), path)
        _write_tasks(meta / "tasks.parquet", self.tasks)
        stats = {k: {name: v.tolist() for name, v in aggregate([s[k] for s in self.stats]).items()}
                 for k in self.stats[0]}
        (meta / "stats.json").write_text(json.dumps(stats, indent=4))
        assert self.shape is not None
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE,
            "total_episodes": len(self.episodes), "total_frames": self.frames, "total_tasks": len(self.tasks),
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB, "fps": FPS,
            "splits": {"train": f"0:{len(self.episodes)}"},
            "data_path": DATA_PATH, "video_path": VIDEO_PATH, "features": features(*self.shape),
        }
        (meta / "info.json").write_text(json.dumps(info, indent=4))
        return {"episodes": len(self.episodes), "frames": self.frames, "tasks": len(self.tasks),
                "undecodable_frames": self.undecodable}


def _arrow(v: np.ndarray) -> pa.Array:
    if v.ndim == 2:  # a fixed-length vector per row, as datasets' Sequence(length=n) stores it
        return pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), v.shape[1])
    return pa.array(v)


def _write_tasks(path: Path, tasks: dict[str, int]) -> None:
    """tasks.parquet as pandas writes LeRobot's DataFrame(task_index, index=task text): the index is the
    column `__index_level_0__`, named in the `pandas` schema metadata so pandas restores it."""
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    order = sorted(tasks, key=tasks.__getitem__)
    table = pa.table({"task_index": pa.array([tasks[t] for t in order], pa.int64()),
                      "__index_level_0__": pa.array(order, pa.string())})
    pq.write_table(table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)}), path)
