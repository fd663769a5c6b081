"""A recording: one MCAP file per episode, self-describing, opened as it is by Foxglove.

Messages are JSON with JSON Schemas; the channels that Foxglove knows use its well-known schema
names (foxglove.CompressedImage, foxglove.RawImage, foxglove.PoseInFrame); the rest are
`openbot.*`. The episode's facts are one MCAP metadata record named `episode` (all values are
strings there, by MCAP's rule: see `EpisodeMeta.to_strings` for how each is written) and one
`/episode/end` message with the stop reason.

The robot writes it (`RecordingWriter`), the gateway checks it (`inspect`), the learner reads it.
"""

from __future__ import annotations

import base64
import io
import json
import math
import re
from collections.abc import Iterator
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from bus.errors import FleetError

if TYPE_CHECKING:
    import numpy as np

STOP_REASONS = ("goal_reached", "collision", "tracking_lost", "operator_release", "timeout")
MODES = ("teleop", "policy")
MIN_START_GOAL_M = 2.0


def _time() -> dict[str, Any]:
    return {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}


def _obj(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": {"timestamp": _time(), **props}}


_NUM = {"type": "number"}
_VEC3 = {"type": "object", "properties": {k: _NUM for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: _NUM for k in "xyzw"}}
_POSE_IN_FRAME = {"type": "object", "properties": {
    "timestamp": _time(), "frame_id": {"type": "string"},
    "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}}}

# topic -> (schema name, JSON schema)
CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "/camera/image": ("foxglove.CompressedImage", _obj(
        frame_id={"type": "string"}, format={"type": "string"},
        data={"type": "string", "contentEncoding": "base64"})),
    "/camera/depth": ("foxglove.RawImage", _obj(
        frame_id={"type": "string"}, width={"type": "integer"}, height={"type": "integer"},
        encoding={"type": "string"}, step={"type": "integer"},
        data={"type": "string", "contentEncoding": "base64"})),
    "/pose": ("foxglove.PoseInFrame", _POSE_IN_FRAME),
    "/goal": ("foxglove.PoseInFrame", _POSE_IN_FRAME),
    "/tracking": ("openbot.Tracking", _obj(source={"type": "string"}, ok={"type": "boolean"},
                                           covariance={"type": "array", "items": _NUM})),
    "/controls": ("openbot.Controls", _obj(left=_NUM, right=_NUM)),
    "/odometry": ("openbot.WheelOdometry", _obj(left_rpm=_NUM, right_rpm=_NUM,
                                                left_ticks={"type": "integer"}, right_ticks={"type": "integer"})),
    "/sonar": ("openbot.Sonar", _obj(distance_cm=_NUM)),
    "/bumper": ("openbot.Bumper", _obj(code={"type": "string"})),
    "/battery": ("openbot.Battery", _obj(volts=_NUM)),
    "/imu": ("openbot.Imu", _obj(gyro={"type": "array", "items": _NUM}, accel={"type": "array", "items": _NUM})),
    "/policy": ("openbot.PolicyStep", _obj(observation={"type": "array", "items": _NUM},
                                           action={"type": "array", "items": _NUM}, version={"type": "string"},
                                           backbone={"type": "string"}, toward={"type": "string"})),
    "/episode/end": ("openbot.EpisodeEnd", _obj(stop_reason={"type": "string"})),
}


@dataclass
class EpisodeMeta:
    request_id: str
    claim_id: str
    user: str
    robot: str
    mode: str  # teleop | policy
    policy_version: str  # "" in teleop
    task: str
    stop_reason: str
    start_goal_m: float  # straight-line distance from start to goal
    picked_up: bool
    steps: int
    started_ns: int
    ended_ns: int

    def to_strings(self) -> dict[str, str]:
        """The `episode` record's values as plain text, as a person reads them in Foxglove or `mcap info`:
        a string as it is, an integer in decimal, a float as Python's shortest round-trip repr, a boolean
        `true` or `false`. (Older recordings JSON-encoded every value, which quoted the strings:
        `"alice"`; numbers and booleans were the same text then. `from_strings` reads both forms.)"""
        return {k: _plain(v) for k, v in asdict(self).items()}

    @classmethod
    def from_strings(cls, d: dict[str, str]) -> EpisodeMeta:
        """Reads an `episode` record in the plain form, or in the old one where every value was JSON
        (`"alice"`, `12`, `true`): a record is the old form when every string field is a JSON string
        literal. Decided per record, not per field, so that a plain task that happens to be quoted
        (`"dock"`) stays as it is."""
        names = {f.name: str(f.type) for f in fields(cls)}
        missing = sorted(set(names) - set(d))
        if missing:
            raise ValueError(f"episode metadata lacks {', '.join(missing)}")
        texts = [d[k] for k, t in names.items() if t == "str"]
        quoted = all(len(v) >= 2 and v[0] == v[-1] == '"' for v in texts)
        values: dict[str, Any] = {}
        for k, t in names.items():
            v = d[k]
            if t == "str":
                values[k] = json.loads(v) if quoted else v
                if not isinstance(values[k], str):
                    raise ValueError(f"episode metadata {k} must be a string")
            elif t == "bool":
                if v not in ("true", "false"):
                    raise ValueError(f"episode metadata {k} must be true or false, not {v!r}")
                values[k] = v == "true"
            elif t == "int":
                if not _INT.fullmatch(v):
                    raise ValueError(f"episode metadata {k} must be int, not {v!r}")
                values[k] = int(v)
            else:  # float: JSON's numbers and Python's repr both read with float()
                try:
                    values[k] = float(v)
                except ValueError:
                    raise ValueError(f"episode metadata {k} must be a number, not {v!r}") from None
        return cls(**values)

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.ended_ns - self.started_ns) / 1e9)


_INT = re.compile(r"-?[0-9]+")


def _plain(v: str | float | bool) -> str:
    # bool before int: True is an int in Python, and must read `true`, not `1`
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def pose_msg(t_ns: int, x: float, y: float, yaw: float, frame: str = "start") -> dict[str, Any]:
    return {"timestamp": stamp(t_ns), "frame_id": frame, "pose": {
        "position": {"x": x, "y": y, "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}}


def jpeg_msg(t_ns: int, jpeg: bytes) -> dict[str, Any]:
    return {"timestamp": stamp(t_ns), "frame_id": "camera", "format": "jpeg",
            "data": base64.b64encode(jpeg).decode()}


def depth_msg(t_ns: int, depth_m: np.ndarray, encoding: str = "16UC1") -> dict[str, Any]:
    """A `/camera/depth` message (foxglove.RawImage) of metric depth (h, w) in metres: `16UC1`
    millimetres (0 where there is no return: non-finite or <= 0; clipped at 65.535 m), as a phone's
    depth API gives it, or `32FC1` metres."""
    import numpy as np  # here, not at the top: the gateway imports this module and never needs numpy

    depth_m = np.asarray(depth_m)
    h, w = depth_m.shape
    if encoding == "16UC1":
        mm = np.where(np.isfinite(depth_m), depth_m * 1000.0, 0.0)
        d = np.rint(np.clip(mm, 0, 65535)).astype("<u2")
        step = 2 * w
    elif encoding == "32FC1":
        d, step = depth_m.astype("<f4"), 4 * w
    else:
        raise ValueError(f"depth encoding {encoding!r}: use 16UC1 (mm) or 32FC1 (m)")
    return {"timestamp": stamp(t_ns), "frame_id": "camera", "width": w, "height": h, "encoding": encoding,
            "step": step, "data": base64.b64encode(d.tobytes()).decode()}


def decode_depth(msg: dict[str, Any]) -> np.ndarray:
    """A `/camera/depth` message -> metric depth (h, w) float32 in metres (0 = no return)."""
    import numpy as np

    h, w, enc = int(msg["height"]), int(msg["width"]), msg["encoding"]
    raw = base64.b64decode(msg["data"])
    if enc == "16UC1":
        return np.frombuffer(raw, "<u2", h * w).reshape(h, w).astype(np.float32) / 1000.0
    if enc == "32FC1":
        return np.frombuffer(raw, "<f4", h * w).reshape(h, w).astype(np.float32)
    raise ValueError(f"unsupported depth encoding {enc!r} (16UC1 or 32FC1)")


class RecordingWriter:
    """Builds one recording in memory: `add` messages in time order, then `finish` for the bytes."""

    def __init__(self) -> None:
        self._buf = io.BytesIO()
        self._w = Writer(self._buf, compression=CompressionType.NONE)
        self._w.start(profile="", library="openbot-fleet")
        self._channels: dict[str, int] = {}

    def add(self, topic: str, t_ns: int, msg: dict[str, Any]) -> None:
        if topic not in self._channels:
            name, schema = CHANNELS[topic]
            sid = self._w.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._w.register_channel(topic, "json", sid)
        self._w.add_message(self._channels[topic], t_ns, json.dumps(msg).encode(), t_ns)

    def finish(self, meta: EpisodeMeta) -> bytes:
        self.add("/episode/end", meta.ended_ns, {"timestamp": stamp(meta.ended_ns), "stop_reason": meta.stop_reason})
        self._w.add_metadata("episode", meta.to_strings())
        self._w.finish()
        return self._buf.getvalue()


@dataclass
class Inspection:
    """What the gateway learned from a recording: its facts, and why the app's rules refuse it."""

    meta: EpisodeMeta
    message_counts: dict[str, int]
    rejection: str | None  # None: acceptable


def inspect(data: bytes) -> Inspection:
    """Checks structure (raises FleetError: not a recording) and the app's rules (Inspection.rejection)."""
    try:
        reader = make_reader(io.BytesIO(data))
        summary = reader.get_summary()
        metas = [m for m in reader.iter_metadata() if m.name == "episode"]
        if summary is None or summary.statistics is None:
            raise ValueError("it has no summary section; finish the MCAP writer")
        if len(metas) != 1:
            raise ValueError(f"it has {len(metas)} `episode` metadata records, expected 1")
        meta = EpisodeMeta.from_strings(dict(metas[0].metadata))
        topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        counts = {topics.get(cid, f"?{cid}"): n for cid, n in summary.statistics.channel_message_counts.items()}
        unknown = sorted(set(counts) - set(CHANNELS))
        if unknown:
            raise ValueError(f"unknown channels {unknown}; see bus/recording.py CHANNELS")
        for ch in summary.channels.values():
            expected = CHANNELS[ch.topic][0]
            got = summary.schemas[ch.schema_id].name
            if got != expected:
                raise ValueError(f"channel {ch.topic} has schema {got}, expected {expected}")
        goal = next((json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/goal"])), None)
    except Exception as e:  # untrusted bytes: the MCAP reader fails in many ways (struct, zstd, unicode...)
        raise FleetError("not_a_recording", f"the upload is not a valid recording: {e}") from e
    return Inspection(meta, counts, _rule_violation(meta, counts, goal))


def _rule_violation(meta: EpisodeMeta, counts: dict[str, int], goal: dict[str, Any] | None) -> str | None:
    if meta.stop_reason not in STOP_REASONS:
        return f"unknown stop reason {meta.stop_reason!r}"
    if meta.mode not in MODES:
        return f"unknown mode {meta.mode!r}"
    if meta.picked_up:
        return "robot picked up during the recording"
    if goal is None or counts.get("/pose", 0) == 0 or counts.get("/controls", 0) == 0:
        return "no goal, poses or controls recorded"
    p = goal["pose"]["position"]
    if min(meta.start_goal_m, math.hypot(p["x"], p["y"])) < MIN_START_GOAL_M:
        return f"start and goal closer than {MIN_START_GOAL_M} m"
    if meta.steps != counts.get("/controls", 0):
        return f"metadata says {meta.steps} steps, {counts.get('/controls', 0)} controls recorded"
    if meta.ended_ns < meta.started_ns:
        return "episode ends before it starts"
    return None


def messages(data: bytes, topics: list[str] | None = None) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log time, decoded message) in time order."""
    reader = make_reader(io.BytesIO(data))
    for _, ch, m in reader.iter_messages(topics=topics):
        yield ch.topic, m.log_time, json.loads(m.data)
