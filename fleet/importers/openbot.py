"""The OpenBot app's recordings (its data collection) as fleet recordings, one per logging run.

The format is the public OpenBot repository's (github.com/isl-org/OpenBot, MIT; docs/import.md cites
each file): the Android app's logger (`LoggerFragment.startLogging`) makes one folder per run,
`Documents/OpenBot/<yyyyMMdd_HHmmss>/`, with `sensor_data/` (`SensorService`'s logs) and `images/`
(`<frame>_preview.jpeg`, the camera frame, and `<frame>_crop.jpeg`, the policy's input), and zips it
as `<yyyyMMdd_HHmmss>.zip`. Each log is text, a header line, then `timestamp[ns],v1,v2,...` rows;
every timestamp is the phone's `SystemClock.elapsedRealtimeNanos()` (sensor events share its base).
OpenBot's trainer (`policy/openbot/associate_frames.py`) reads the logs tolerantly (commas, spaces or
tabs; a `#` line is a comment) and pairs each frame of `rgbFrames.txt` with the last control before
it; so does this reader, one fleet step per frame.

A fleet recording wants a pose relative to the start and a goal; OpenBot logs neither directly. The
pose comes from the robots' own estimator (robots.app.ekf: wheel odometry from the rpm log, the
phone's gyro for the heading, the phone's 6-DoF pose where it logged one), and the goal of an
imported teleop drive is where the operator drove to: the last pose (docs/import.md).
"""

from __future__ import annotations

import math
import re
import zipfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Protocol

import numpy as np

from bus.errors import FleetError
from bus.recording import EpisodeMeta, RecordingWriter, jpeg_msg, pose_msg, stamp
from contracts.policy.geometry import OPENBOT, Body
from robots.app.ekf import PoseEKF

# ---- the format's facts (docs/import.md names the OpenBot file each comes from) ----
CTRL_LOG, FRAME_LOG = "sensor_data/ctrlLog.txt", "sensor_data/rgbFrames.txt"
REQUIRED = (CTRL_LOG, FRAME_LOG)  # without these two there are no steps: a frame and its control
IMAGE_KINDS = ("preview", "crop")  # images/<frame>_preview.jpeg (the camera), <frame>_crop.jpeg (the policy's input)
#: ctrlLog holds `(int) (control * speedMultiplier)`, control in [-1, 1], the multiplier 128, 192 or
#: 255 (Vehicle.java): the duty the app sent, -255..255. OpenBot's trainer divides by 255 (dataloader.py).
CTRL_FULL_SCALE = 255.0
#: The first app's vehicleLog.txt (voltage, left ticks, right ticks, sonar cm): ticks since the last
#: report, from an optical encoder disk with 20 holes (openbot_v1_nano.ino's sendVehicleData, and the
#: current firmware's TICKS_PER_REV for that disk).
V1_TICKS_PER_REV = 20
SENSOR_LOGS = {  # file -> number of values after the timestamp
    "ctrlLog.txt": 2, "rgbFrames.txt": 1, "wheelsLog.txt": 2, "sonarLog.txt": 1, "voltageLog.txt": 1,
    "bumperLog.txt": 1, "vehicleLog.txt": 4, "gyroscopeLog.txt": 3, "accelerometerLog.txt": 3,
    "gravityLog.txt": 3, "poseLog.txt": 15,
}
PHONE_FRAME_LOGS = ("gyroscopeLog.txt", "accelerometerLog.txt", "gravityLog.txt", "poseLog.txt")
FOLDER_TIME = "%Y%m%d_%H%M%S"  # LoggerFragment's folder name: when logging started, the phone's local time

# ---- how they are read ----
WHEELS_FRESH_NS = 2_000_000_000  # an older rpm reading drives nothing (the app reports each 0.5 s, v1 each 1 s)
GYRO_FRESH_NS = 500_000_000
MIN_GRAVITY = 5.0  # m/s^2: a mean acceleration weaker than this does not say where up is
SEARCH_DEPTH = 3  # dataset/train_data/<session>/<recording>: OpenBot's trainer's layout (policy/README.md)
_FOLDER_TIME_RE = re.compile(r"(\d{8}_\d{6})")


class ConversionError(ValueError):
    """One recording cannot be converted; the others go on (the importer reports and skips it)."""


# ---- where a recording's files are: a folder, or the app's zip of one ----

class Source(Protocol):
    name: str  # the recording's name: its folder's (or zip's) path below the imported one, `-` for `/`

    def read(self, rel: str) -> bytes | None: ...

    def names(self, folder: str) -> list[str]:
        """The file names in `folder` (`images`, `sensor_data`)."""

    def mtime_ns(self, rel: str) -> int | None: ...


@dataclass
class FolderSource:
    root: Path
    name: str

    def read(self, rel: str) -> bytes | None:
        try:
            return (self.root / rel).read_bytes()
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
            return None

    def names(self, folder: str) -> list[str]:
        d = self.root / folder
        return sorted(p.name for p in d.iterdir() if p.is_file()) if d.is_dir() else []

    def mtime_ns(self, rel: str) -> int | None:
        p = self.root / rel
        return p.stat().st_mtime_ns if p.exists() else None


@dataclass
class ZipSource:
    """The app's zip of a recording (`ZipUtil.pack` of the folder: `sensor_data/...` at its root), or
    one zipped with the folder itself at its root."""

    path: Path
    name: str
    prefix: str = ""
    _members: dict[str, zipfile.ZipInfo] = field(default_factory=dict)
    _zip: zipfile.ZipFile | None = None

    def __post_init__(self) -> None:
        self._zip = zipfile.ZipFile(self.path)
        infos = self._zip.infolist()
        log = next((i.filename for i in infos if i.filename.endswith("sensor_data/ctrlLog.txt")
                    or i.filename.endswith("sensor_data/rgbFrames.txt")), None)
        self.prefix = "" if log is None else log[:log.index("sensor_data/")]
        self._members = {i.filename[len(self.prefix):]: i for i in infos
                         if i.filename.startswith(self.prefix) and not i.is_dir()}

    def read(self, rel: str) -> bytes | None:
        info = self._members.get(rel)
        if info is None or self._zip is None:
            return None
        try:
            return self._zip.read(info)
        except (zipfile.BadZipFile, OSError, EOFError) as e:
            raise ConversionError(f"{self.path}: {rel} cannot be read from the zip ({e})") from e

    def names(self, folder: str) -> list[str]:
        head = folder.rstrip("/") + "/"
        return sorted(k[len(head):] for k in self._members if k.startswith(head) and "/" not in k[len(head):])

    def mtime_ns(self, rel: str) -> int | None:
        info = self._members.get(rel)
        if info is None:
            return None
        return int(datetime(*info.date_time).timestamp() * 1e9)


def missing(src: Source) -> list[str]:
    """The files a recording needs and lacks: both logs, and at least one frame in images/."""
    lacks = [rel for rel in REQUIRED if rel.split("/")[1] not in src.names("sensor_data")]
    if not any(n.endswith(f"_{k}.jpeg") for n in src.names("images") for k in IMAGE_KINDS):
        lacks.append("images/<frame>_preview.jpeg or images/<frame>_crop.jpeg")
    return lacks


def find(path: Path) -> tuple[list[Source], list[tuple[str, list[str]]]]:
    """The recordings in `path` (a recording's folder or zip, or a folder of them, up to SEARCH_DEPTH
    levels down), and those that lack a file they need (name, what is missing). Raises FleetError
    `not_openbot` when there is no complete recording: `path` is not an OpenBot data set."""
    if not path.exists():
        raise FleetError("not_found", f"{path} does not exist; give an OpenBot recording's folder or zip, or a "
                         "folder of them")
    found = list(_candidates(path.resolve(), path.resolve(), 0))
    if not found:
        raise FleetError("not_openbot", f"{path} is not an OpenBot data set: neither it nor its subfolders (down to "
                         f"{SEARCH_DEPTH} levels) hold a recording, a folder with {CTRL_LOG}, {FRAME_LOG} and "
                         "images/<frame>_preview.jpeg (or the app's zip of one); give the folder the OpenBot app "
                         "wrote (Documents/OpenBot/<yyyyMMdd_HHmmss>) or a folder of them")
    complete, incomplete = [], []
    for src in found:
        lacks = missing(src)
        if lacks:
            incomplete.append((src.name, lacks))
        else:
            complete.append(src)
    if not complete:
        said = "; ".join(f"{name} lacks {', '.join(lacks)}" for name, lacks in incomplete[:5])
        more = f" (and {len(incomplete) - 5} more)" if len(incomplete) > 5 else ""
        raise FleetError("not_openbot", f"{path} is not an OpenBot data set: {said}{more}; an OpenBot recording "
                         f"holds {CTRL_LOG}, {FRAME_LOG} and its frames in images/")
    return complete, incomplete


def _candidates(path: Path, top: Path, depth: int) -> Iterator[Source]:
    name = path.name if path == top else "-".join(path.relative_to(top).parts)
    if path.is_file():
        if path.suffix.lower() == ".zip" and zipfile.is_zipfile(path):
            src = ZipSource(path, name[:-4] if name.lower().endswith(".zip") else name)
            if src.names("sensor_data") or src.names("images"):
                yield src
        return
    if (path / "sensor_data").is_dir() or (path / "images").is_dir():
        yield FolderSource(path, name)
        return  # a recording's own folders hold no recordings (and images/ may hold 10^5 files)
    if depth >= SEARCH_DEPTH:
        return
    for child in sorted(path.iterdir()):
        if not child.name.startswith("."):
            yield from _candidates(child, top, depth + 1)


# ---- the logs ----

@dataclass
class Log:
    """One log's rows in time order: `t` the boot-clock ns, `v` the values (float, or str columns)."""

    t: np.ndarray
    v: list[tuple[str, ...]]
    malformed: int = 0

    def __len__(self) -> int:
        return len(self.t)

    def floats(self) -> np.ndarray:
        return np.asarray([[float(x) for x in row] for row in self.v], np.float64).reshape(len(self.v), -1)


def parse_log(text: str, values: int) -> Log:
    """OpenBot's text log (associate_frames.read_file_list's reading: `,`, spaces and tabs separate,
    `#` starts a comment; the header is its first line, skipped where it does not start with a
    number). A row with fewer than `values` values or a timestamp that is not a number (a line cut
    by the app's end) is counted in `malformed`, not read."""
    rows: list[tuple[int, tuple[str, ...]]] = []
    bad = 0
    for i, line in enumerate(text.splitlines()):
        tokens = line.replace(",", " ").replace("\t", " ").split()
        if not tokens or tokens[0].startswith("#"):
            continue
        try:
            t = int(tokens[0])
        except ValueError:
            if i > 0:
                bad += 1
            continue  # the header
        if len(tokens) < 1 + values:
            bad += 1
            continue
        rows.append((t, tuple(tokens[1:1 + values])))
    rows.sort(key=lambda r: r[0])
    return Log(np.asarray([t for t, _ in rows], np.int64), [v for _, v in rows], bad)


def _numeric(log: Log) -> tuple[np.ndarray, np.ndarray, int]:
    """A log's rows whose values are all numbers: (t, values), and how many were not."""
    keep, vals = [], []
    for i, row in enumerate(log.v):
        try:
            vals.append([float(x) for x in row])
            keep.append(i)
        except ValueError:
            pass
    n = len(log.v[0]) if log.v else 0
    return log.t[keep], np.asarray(vals, np.float64).reshape(len(keep), n), len(log.v) - len(keep)


# ---- the phone on the robot ----

def robot_axes(gravity_dev: np.ndarray) -> np.ndarray | None:
    """Rows: the robot's forward, left and up axes in the phone's frame (Android's: x right, y up, z
    out of the screen, in portrait). Up is the mean of the accelerometer or the gravity sensor, which
    point up at rest (Android's sensor conventions); forward is where the rear camera looks (-z),
    levelled. None when gravity says nothing or the camera looks straight up or down."""
    g = np.asarray(gravity_dev, np.float64)
    if not np.all(np.isfinite(g)) or np.linalg.norm(g) < MIN_GRAVITY:
        return None
    up = g / np.linalg.norm(g)
    cam = np.array([0.0, 0.0, -1.0])
    fwd = cam - (cam @ up) * up
    if np.linalg.norm(fwd) < 0.5:
        return None
    fwd /= np.linalg.norm(fwd)
    return np.stack([fwd, np.cross(up, fwd), up])


def quat_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def phone_poses(values: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """poseLog rows (Android's TYPE_POSE_6DOF: the rotation quaternion x, y, z, w, then the translation
    x, y, z, then deltas and a sequence number), read as the phone's pose in a world frame (device
    to world, as Android's rotation sensors give it) -> the robot's (x, y, yaw) on the floor, in the
    frame of the first row (x forward, y left)."""
    rot = [quat_matrix(*row[0:4]) for row in values]
    pos = values[:, 4:7]
    fwd0, left0 = rot[0] @ axes[0], rot[0] @ axes[1]
    d = pos - pos[0]
    out = np.empty((len(values), 3))
    out[:, 0], out[:, 1] = d @ fwd0, d @ left0
    for i, r in enumerate(rot):
        f = r @ axes[0]
        out[i, 2] = math.atan2(float(f @ left0), float(f @ fwd0))
    return out


# ---- one recording, read ----

@dataclass(frozen=True)
class Step:
    """One fleet step: a frame and the control then; what the body and phone said since the last step."""

    t_ns: int  # the phone's boot clock
    image: str  # the frame's file in the source
    left: float  # [-1, 1]
    right: float
    pose: tuple[float, float, float] | None = None  # relative to the start (robots.app.runner's frame)
    tracking: tuple[str, bool, tuple[float, ...]] | None = None  # source, ok, covariance (robots.app.ekf)
    rpm: tuple[float, float] | None = None
    ticks: tuple[int, int] | None = None
    sonar_cm: float | None = None
    volts: float | None = None
    bump: str | None = None
    gyro: tuple[float, float, float] | None = None  # rad/s, the robot's frame (x forward, z up)
    accel: tuple[float, float, float] | None = None  # m/s^2, the robot's frame


@dataclass
class Recording:
    """One OpenBot recording converted to fleet steps; `mcap` writes it."""

    name: str
    source: Source
    steps: list[Step]
    epoch_offset_ns: int  # boot clock + this = Unix time
    image_kind: str
    pose_source: str  # what the poses were estimated from ("" when there are none)
    dropped: dict[str, int]  # frames of rgbFrames.txt that are no step, by why
    logs_used: list[str]
    logs_not_carried: list[str]  # sensor_data/ files present that the fleet's recording has no place for
    malformed: dict[str, int]  # log -> rows that could not be read
    notes: list[str] = field(default_factory=list)

    @property
    def goal(self) -> tuple[float, float] | None:
        """Where the operator drove to: the last pose (the goal of an imported teleop drive)."""
        last = next((s.pose for s in reversed(self.steps) if s.pose is not None), None)
        return None if last is None else (last[0], last[1])

    @property
    def start_goal_m(self) -> float:
        g = self.goal
        return 0.0 if g is None else math.hypot(*g)

    @property
    def duration_s(self) -> float:
        return (self.steps[-1].t_ns - self.steps[0].t_ns) / 1e9 if self.steps else 0.0

    def summary(self) -> dict[str, object]:
        return {"name": self.name, "steps": len(self.steps), "duration_s": round(self.duration_s, 3),
                "start_goal_m": round(self.start_goal_m, 3), "pose_source": self.pose_source,
                "images": self.image_kind, "frames_dropped": dict(self.dropped), "logs_used": self.logs_used,
                "logs_not_carried": self.logs_not_carried, "malformed_rows": dict(self.malformed),
                "notes": list(self.notes)}


def _read_log(src: Source, file: str, used: list[str], malformed: dict[str, int]) -> Log | None:
    raw = src.read(f"sensor_data/{file}")
    if raw is None:
        return None
    log = parse_log(raw.decode("utf-8", errors="replace"), SENSOR_LOGS[file])
    if log.malformed:
        malformed[file] = log.malformed
    if len(log):
        used.append(file)
    return log


def _jpeg_ok(data: bytes | None) -> bool:
    """A whole JPEG: its start-of-image marker, and its end-of-image marker (a frame cut short by the
    app's end lacks it), padding aside. Cheap: the frames are copied as they are, not decoded."""
    return data is not None and data[:3] == b"\xff\xd8\xff" and data.rstrip(b"\0").endswith(b"\xff\xd9")


def _epoch_offset(src: Source, first_ns: int, last_ns: int) -> tuple[int, str]:
    """Boot clock -> Unix time: the folder's name is when logging started (phone local time, read in
    this machine's time zone); else the frame log's modification time is when it ended."""
    m = _FOLDER_TIME_RE.search(src.name)
    if m:
        try:
            started = datetime.strptime(m.group(1), FOLDER_TIME).astimezone()
            return int(started.timestamp() * 1e9) - first_ns, ""
        except ValueError:
            pass
    mtime = src.mtime_ns(FRAME_LOG) or 0
    return mtime - last_ns, ("the folder's name is no yyyyMMdd_HHmmss time: the times are from "
                             f"{FRAME_LOG}'s modification time")


def read(src: Source, images: str = "auto", max_fps: float = 10.0, body: Body = OPENBOT) -> Recording:
    """Reads one recording into fleet steps; ConversionError when it has none to give."""
    used: list[str] = []
    malformed: dict[str, int] = {}
    logs = {f: _read_log(src, f, used, malformed) for f in SENSOR_LOGS}
    frames, ctrl = logs["rgbFrames.txt"], logs["ctrlLog.txt"]
    if frames is None or not len(frames):
        raise ConversionError(f"{FRAME_LOG} lists no frames")
    if ctrl is None or not len(ctrl):
        raise ConversionError(f"{CTRL_LOG} holds no controls")
    ct, cv, bad_ctrl = _numeric(ctrl)
    if not len(ct):
        raise ConversionError(f"{CTRL_LOG} holds no numeric controls ({bad_ctrl} rows)")
    files = set(src.names("images"))
    if images == "auto":
        images = next((k for k in IMAGE_KINDS if any(n.endswith(f"_{k}.jpeg") for n in files)), "preview")
    if images not in IMAGE_KINDS:
        raise ValueError(f"images {images!r}: use auto, preview or crop")

    dropped: Counter[str] = Counter()
    period_ns = int(1e9 / max_fps) if max_fps > 0 else 0
    kept: list[tuple[int, str, float, float]] = []
    for t, (frame,) in zip(frames.t.tolist(), frames.v, strict=True):
        i = int(np.searchsorted(ct, t, side="right")) - 1  # the last control at or before the frame
        if i < 0:
            dropped["before the first control"] += 1
            continue
        try:
            name = f"{int(float(frame))}_{images}.jpeg"
        except ValueError:
            dropped["no frame number"] += 1
            continue
        if name not in files:
            dropped[f"no images/<frame>_{images}.jpeg"] += 1
            continue
        if kept and t - kept[-1][0] < period_ns:
            dropped["over --max-fps"] += 1
            continue
        if not _jpeg_ok(src.read(f"images/{name}")):
            dropped["not a whole JPEG"] += 1
            continue
        left, right = (float(np.clip(c / CTRL_FULL_SCALE, -1.0, 1.0)) for c in cv[i])
        kept.append((t, f"images/{name}", left, right))
    if not kept:
        why = ", ".join(f"{n} {k}" for k, n in dropped.items()) or "none listed"
        raise ConversionError(f"no frame of {FRAME_LOG} has its image and a control before it ({why})")

    sensors = _Sensors(logs, body)
    steps, pose_source, notes = sensors.steps(kept)
    first = min(int(log.t[0]) for log in logs.values() if log is not None and len(log))  # logging's start
    offset, note = _epoch_offset(src, first, int(frames.t[-1]))
    notes = [*notes, *([note] if note else [])]
    if sensors.axes is None:  # what only the phone's frame would have made sense of
        used = [f for f in used if f not in PHONE_FRAME_LOGS]
    not_carried = [f for f in src.names("sensor_data") if f not in SENSOR_LOGS]
    return Recording(src.name, src, steps, offset, images, pose_source, dict(dropped), used, not_carried,
                     malformed, notes)


class _Series:
    """A numeric log's rows, looked up by step: the latest at a time, the ones in an interval."""

    def __init__(self, t: np.ndarray, v: np.ndarray):
        self.t, self.v = t, v

    @staticmethod
    def of(log: Log | None) -> _Series | None:
        if log is None or not len(log):
            return None
        t, v, _ = _numeric(log)
        return _Series(t, v) if len(t) else None

    def latest(self, t_ns: int, fresh_ns: int | None = None) -> np.ndarray | None:
        i = int(np.searchsorted(self.t, t_ns, side="right")) - 1
        if i < 0 or (fresh_ns is not None and t_ns - int(self.t[i]) > fresh_ns):
            return None
        return self.v[i]

    def between(self, after_ns: int | None, t_ns: int) -> np.ndarray:
        lo = 0 if after_ns is None else int(np.searchsorted(self.t, after_ns, side="right"))
        return self.v[lo:int(np.searchsorted(self.t, t_ns, side="right"))]

    def mean(self) -> np.ndarray:
        return self.v.mean(axis=0)


class _Sensors:
    """The body's and the phone's logs of one recording, and the poses the robots' EKF makes of them."""

    def __init__(self, logs: dict[str, Log | None], body: Body):
        self.body = body
        self.notes: list[str] = []
        self.wheels = _Series.of(logs["wheelsLog.txt"])
        self.ticks: _Series | None = None
        self.sonar = _Series.of(logs["sonarLog.txt"])
        self.volts = _Series.of(logs["voltageLog.txt"])
        vehicle = _Series.of(logs["vehicleLog.txt"])
        if vehicle is not None:  # the first app: voltage, ticks left and right since the last report, sonar
            self.volts = self.volts or _Series(vehicle.t, vehicle.v[:, 0:1])
            self.sonar = self.sonar or _Series(vehicle.t, vehicle.v[:, 3:4])
            self.ticks = _Series(vehicle.t, np.cumsum(vehicle.v[:, 1:3], axis=0))
            if self.wheels is None and len(vehicle.t) > 1:
                dt_min = np.diff(vehicle.t) / 60e9
                rpm = vehicle.v[1:, 1:3] / V1_TICKS_PER_REV / np.maximum(dt_min, 1e-9)[:, None]
                self.wheels = _Series(vehicle.t[1:], rpm)  # the first report's interval is unknown
        bumper = logs["bumperLog.txt"]
        self.bumper = bumper if bumper is not None and len(bumper) else None
        self.gyro = _Series.of(logs["gyroscopeLog.txt"])
        self.accel = _Series.of(logs["accelerometerLog.txt"])
        gravity = _Series.of(logs["gravityLog.txt"]) or self.accel
        self.axes = robot_axes(gravity.mean()) if gravity is not None else None
        pose = _Series.of(logs["poseLog.txt"])
        self.pose: _Series | None = None
        if pose is not None and self.axes is None:
            self.notes.append("poseLog.txt not used: without accelerometerLog.txt or gravityLog.txt there is no "
                              "telling the floor from the phone's frame")
        elif pose is not None:
            self.pose = _Series(pose.t, phone_poses(pose.v, self.axes))
        if self.gyro is not None and self.axes is None:
            self.notes.append("gyroscopeLog.txt not used: without accelerometerLog.txt or gravityLog.txt there "
                              "is no telling the robot's up axis from the phone's frame")

    def source(self) -> str:
        parts = [name for name, s in (("poseLog", self.pose), ("wheels", self.wheels)) if s is not None]
        if parts and self.gyro is not None and self.axes is not None:
            parts.append("gyro")
        return "+".join(parts)

    def steps(self, kept: list[tuple[int, str, float, float]]) -> tuple[list[Step], str, list[str]]:
        source = self.source()
        ekf = PoseEKF(self.body) if source else None
        start: tuple[float, float, float] | None = None
        out: list[Step] = []
        prev: int | None = None
        for t, image, left, right in kept:
            pose = tracking = None
            if ekf is not None:
                ekf.step((t - prev) / 1e9 if prev is not None else 0.0, self._wheel_speeds(t), self._yaw_rate(prev, t),
                         self._pose(prev, t))
                est = ekf.estimate()
                if start is None:
                    start = (est.x, est.y, est.theta)
                pose = _relative(start, (est.x, est.y, est.theta))
                tracking = (est.source, not est.tracking_lost, est.covariance)
            out.append(Step(t, image, left, right, pose, tracking, *self._body(prev, t), *self._imu(t)))
            prev = t
        return out, source, self.notes

    def _wheel_speeds(self, t: int) -> tuple[float, float] | None:
        rpm = self.wheels.latest(t, WHEELS_FRESH_NS) if self.wheels is not None else None
        return None if rpm is None else (self.body.rpm_to_mps(float(rpm[0])), self.body.rpm_to_mps(float(rpm[1])))

    def _yaw_rate(self, prev: int | None, t: int) -> float | None:
        if self.gyro is None or self.axes is None:
            return None
        since = self.gyro.between(prev, t)
        w = since.mean(axis=0) if len(since) else self.gyro.latest(t, GYRO_FRESH_NS)
        return None if w is None else float(self.axes[2] @ w)  # about the robot's up axis: positive left

    def _pose(self, prev: int | None, t: int) -> tuple[float, float, float] | None:
        if self.pose is None:
            return None
        since = self.pose.between(prev, t)
        return None if not len(since) else (float(since[-1][0]), float(since[-1][1]), float(since[-1][2]))

    def _body(self, prev: int | None, t: int) -> tuple[tuple[float, float] | None, tuple[int, int] | None,
                                                        float | None, float | None, str | None]:
        """rpm, ticks, sonar, volts, bump: the readings that arrived since the previous step (as the
        robots record a reading once, at the step that got it)."""
        def new(s: _Series | None) -> np.ndarray | None:
            if s is None:
                return None
            since = s.between(prev, t)
            return since[-1] if len(since) else None

        rpm, ticks, sonar, volts = new(self.wheels), new(self.ticks), new(self.sonar), new(self.volts)
        bump = None
        if self.bumper is not None:
            lo = 0 if prev is None else int(np.searchsorted(self.bumper.t, prev, side="right"))
            hi = int(np.searchsorted(self.bumper.t, t, side="right"))
            bump = self.bumper.v[hi - 1][0] if hi > lo else None
        return (None if rpm is None else (float(rpm[0]), float(rpm[1])),
                None if ticks is None else (int(ticks[0]), int(ticks[1])),
                None if sonar is None else float(sonar[0]), None if volts is None else float(volts[0]), bump)

    def _imu(self, t: int) -> tuple[tuple[float, float, float] | None, tuple[float, float, float] | None]:
        if self.axes is None:
            return None, None  # the fleet's IMU is in the robot's frame, z up; the phone's cannot be turned into it
        g = self.gyro.latest(t, GYRO_FRESH_NS) if self.gyro is not None else None
        a = self.accel.latest(t, GYRO_FRESH_NS) if self.accel is not None else None
        return _vec3(None if g is None else self.axes @ g), _vec3(None if a is None else self.axes @ a)


def _vec3(v: np.ndarray | None) -> tuple[float, float, float] | None:
    return None if v is None else (float(v[0]), float(v[1]), float(v[2]))


def _relative(start: tuple[float, float, float], pose: tuple[float, float, float]) -> tuple[float, float, float]:
    """A pose in the start's frame (robots.app.runner.relative's)."""
    x0, y0, th0 = start
    dx, dy = pose[0] - x0, pose[1] - y0
    c, s = math.cos(th0), math.sin(th0)
    return c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(pose[2] - th0), math.cos(pose[2] - th0))


# ---- one recording, written ----

@dataclass(frozen=True)
class Filing:
    """Whose recording it is: the episode metadata the fleet's claim gives (empty without a site)."""

    user: str
    robot: str
    task: str
    request_id: str = ""
    claim_id: str = ""


STOP_REASON = "operator_release"  # the operator switched logging off: OpenBot's only way to end a recording


def mcap(rec: Recording, filing: Filing) -> bytes:
    """The recording as the fleet's MCAP (bus/recording.py), as robots.app.recorder writes one: per
    step the frame, the pose and its tracking, the body's readings, the IMU, the control."""
    w = RecordingWriter()
    off = rec.epoch_offset_ns
    t0 = rec.steps[0].t_ns + off
    goal = rec.goal
    if goal is not None:
        w.add("/goal", t0, pose_msg(t0, goal[0], goal[1], 0.0))
    for s in rec.steps:
        t = s.t_ns + off
        ts = stamp(t)
        jpeg = rec.source.read(s.image)
        if not _jpeg_ok(jpeg):
            raise ConversionError(f"{s.image} changed while it was imported: it is no longer a whole JPEG")
        assert jpeg is not None
        w.add("/camera/image", t, jpeg_msg(t, jpeg))
        if s.pose is not None and s.tracking is not None:
            w.add("/pose", t, pose_msg(t, *s.pose))
            w.add("/tracking", t, {"timestamp": ts, "source": s.tracking[0], "ok": s.tracking[1],
                                   "covariance": list(s.tracking[2])})
        if s.rpm is not None or s.ticks is not None:
            rpm, ticks = s.rpm or (0.0, 0.0), s.ticks or (0, 0)
            w.add("/odometry", t, {"timestamp": ts, "left_rpm": rpm[0], "right_rpm": rpm[1],
                                   "left_ticks": ticks[0], "right_ticks": ticks[1]})
        if s.sonar_cm is not None:
            w.add("/sonar", t, {"timestamp": ts, "distance_cm": s.sonar_cm})
        if s.bump is not None:
            w.add("/bumper", t, {"timestamp": ts, "code": s.bump})
        if s.volts is not None:
            w.add("/battery", t, {"timestamp": ts, "volts": s.volts})
        if s.gyro is not None or s.accel is not None:
            w.add("/imu", t, {"timestamp": ts, "gyro": list(s.gyro or ()), "accel": list(s.accel or ())})
        w.add("/controls", t, {"timestamp": ts, "left": s.left, "right": s.right})
    meta = EpisodeMeta(request_id=filing.request_id, claim_id=filing.claim_id, user=filing.user, robot=filing.robot,
                       mode="teleop", policy_version="", task=filing.task, stop_reason=STOP_REASON,
                       start_goal_m=rec.start_goal_m, picked_up=False, steps=len(rec.steps), started_ns=t0,
                       ended_ns=rec.steps[-1].t_ns + off)
    return w.finish(meta)
