"""Recordings and journals as MCAP files that Foxglove opens, with a `/log` channel for its Log panel.

A recording is already Foxglove MCAP (bus/recording.py); its export is the same messages under a
readable name, plus `foxglove.Log` lines for the episode's facts (who, what, how it ended, where
tracking was lost or the bumper hit), `foxglove.FrameTransform`s on `/tf` that place the robot, its
camera and the goal in the 3D panel (fleet/export/transforms.py), the `episode` metadata record in
its plain form (whichever form the recording has), and an `export` record naming the source blob.
A journal becomes one file: each event JSON-encoded on `/<stream>` with fleet.replay's `fleet.Event`
JSON Schema, plus one human-readable `foxglove.Log` line per event. Secret fields never leave.
"""

from __future__ import annotations

import io
import json
import math
import re
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from bus.envelope import Event
from bus.errors import FleetError
from bus.journal import read_events
from bus.recording import CHANNELS, EpisodeMeta, stamp
from bus.service import redact_fields
from contracts.gateway import SECRET_FIELDS as GATEWAY_SECRETS
from contracts.gateway import ClaimExpired, EpisodeRejected, RequestCancelled, RequestExpired, UserDisabled
from fleet.export.transforms import FRAME_TRANSFORM_SCHEMA, TF_TOPIC, transforms
from fleet.replay import DOMAINS, EVENT_SCHEMA, domain_of, jsonable

LOG_TOPIC = "/log"
# foxglove.Log's levels (its LogLevel enum)
DEBUG, INFO, WARNING, ERROR = 1, 2, 3, 4
LOG_SCHEMA = json.dumps({
    "title": "foxglove.Log", "description": "A log message", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                       "nsec": {"type": "integer", "minimum": 0}}},
        "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5], "description": "UNKNOWN, DEBUG, INFO, WARNING, "
                  "ERROR, FATAL"},
        "message": {"type": "string"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}).encode()
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def log_msg(t_ns: int, level: int, message: str, name: str) -> dict[str, Any]:
    return {"timestamp": stamp(t_ns), "level": level, "message": message, "name": name, "file": "", "line": 0}


def recording_name(ep: dict[str, Any]) -> str:
    """`<user>/<robot>-<request>-<sha8>.mcap`; names are made file-safe (claim and request ids may hold `/`)."""
    def safe(s: str) -> str:
        return _UNSAFE.sub("_", s).strip("._") or "_"
    return f"{safe(ep['user'])}/{safe(ep['robot'])}-{safe(ep['request_id'])}-{ep['sha'][:8]}.mcap"


# ---- recordings ---------------------------------------------------------------------------------

def episode_logs(meta: EpisodeMeta, data: bytes) -> list[tuple[int, dict[str, Any]]]:
    """The episode's story as log lines: its start, tracking lost/regained, bumps, and how it ended."""
    name = f"{meta.user}/{meta.robot}"
    drive = f"policy {meta.policy_version}" if meta.mode == "policy" else "teleop"
    out = [(meta.started_ns, log_msg(meta.started_ns, INFO, f"episode of request {meta.request_id} "
                                     f"(claim {meta.claim_id}): {drive}, task {meta.task!r}, goal "
                                     f"{meta.start_goal_m:.2f} m away", name))]
    tracking_ok = True
    for _, ch, m in make_reader(io.BytesIO(data)).iter_messages(topics=["/tracking", "/bumper"]):
        msg = json.loads(m.data)
        if ch.topic == "/bumper" and msg.get("code"):
            out.append((m.log_time, log_msg(m.log_time, WARNING, f"bumper {msg['code']}", name)))
        elif ch.topic == "/tracking" and bool(msg.get("ok", True)) != tracking_ok:
            tracking_ok = not tracking_ok
            text = "tracking regained" if tracking_ok else f"tracking lost; pose from {msg.get('source', '?')}"
            out.append((m.log_time, log_msg(m.log_time, INFO if tracking_ok else WARNING, text, name)))
    level = INFO if meta.stop_reason in ("goal_reached", "operator_release") else WARNING
    out.append((meta.ended_ns, log_msg(meta.ended_ns, level, f"stopped: {meta.stop_reason} after {meta.steps} "
                                       f"steps, {meta.duration_s:.1f} s", name)))
    return out


def _meta_of(data: bytes) -> EpisodeMeta:
    for m in make_reader(io.BytesIO(data)).iter_metadata():
        if m.name == "episode":
            return EpisodeMeta.from_strings(dict(m.metadata))
    raise FleetError("not_a_recording", "the recording has no `episode` metadata record")


def write_recording(data: bytes, sha: str, out: Path) -> dict[str, int]:
    """Writes the recording's messages plus `/log` and `/tf` to `out` (zstd chunks), checks what it
    wrote reads back the same, and returns the message count per channel."""
    meta = _meta_of(data)
    logs = sorted(episode_logs(meta, data), key=lambda x: x[0])
    tf = transforms(data)
    reader = make_reader(io.BytesIO(data))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="openbot-fleet export")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        log_channel = w.register_channel(LOG_TOPIC, "json", w.register_schema("foxglove.Log", "jsonschema",
                                                                               LOG_SCHEMA))
        tf_channel = w.register_channel(TF_TOPIC, "json", w.register_schema(
            "foxglove.FrameTransform", "jsonschema", json.dumps(FRAME_TRANSFORM_SCHEMA).encode()))
        # sorted is stable: at one time a transform comes before the log line, both before the message
        added = sorted([(t, tf_channel, m) for t, m in tf] + [(t, log_channel, m) for t, m in logs],
                       key=lambda x: x[0])
        pending = iter(added)
        nxt = next(pending, None)

        def flush_added(until_ns: float) -> None:
            nonlocal nxt
            while nxt is not None and nxt[0] <= until_ns:
                w.add_message(nxt[1], nxt[0], json.dumps(nxt[2]).encode(), nxt[0])
                nxt = next(pending, None)

        for schema, ch, m in reader.iter_messages(log_time_order=True):
            if ch.id not in channels:
                sid = 0
                if schema is not None:
                    if schema.id not in schemas:
                        schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schemas[schema.id]
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
            flush_added(m.log_time)  # log lines and transforms stay in time order among the messages
            w.add_message(channels[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        flush_added(math.inf)
        for rec in reader.iter_metadata():
            # an older recording's `episode` record has JSON-quoted strings: the export writes the plain form
            w.add_metadata(rec.name, meta.to_strings() if rec.name == "episode" else dict(rec.metadata))
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.add_metadata("export", {"source_sha256": sha, "source_bytes": str(len(data))})
        w.finish()
    counts = _verify(tmp, _counts(data), {LOG_TOPIC: len(logs), TF_TOPIC: len(tf)})
    tmp.replace(out)
    return counts


def _counts(data: bytes | Path) -> dict[str, int]:
    src = io.BytesIO(data) if isinstance(data, bytes) else open(data, "rb")  # noqa: SIM115 - closed below
    with src:
        summary = make_reader(src).get_summary()
    if summary is None or summary.statistics is None:
        raise FleetError("not_a_recording", "the MCAP file has no summary section")
    topics = {cid: ch.topic for cid, ch in summary.channels.items()}
    return {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}


def _verify(path: Path, source: dict[str, int], added: dict[str, int]) -> dict[str, int]:
    got = _counts(path)
    want = {**source, **{k: n for k, n in added.items() if n}}
    if got != want:
        raise FleetError("internal", f"{path} reads back with {got} messages per channel, expected {want}; "
                         "the disk may be full")
    unknown = sorted(set(got) - set(CHANNELS) - {LOG_TOPIC, TF_TOPIC})
    if unknown:
        raise FleetError("not_a_recording", f"the recording has channels {unknown} that bus/recording.py "
                         "does not define")
    return got


# ---- journals -----------------------------------------------------------------------------------

def _redactor(service: str) -> Callable[[Event], Event]:
    # The gateway's secret field names are stripped from every stream, whatever the service: a
    # journal of a service this code does not know may still hold them.
    secret = set(GATEWAY_SECRETS) | (set(domain_of(service).secret_fields) if service in DOMAINS else set())
    return redact_fields(*sorted(secret))


def event_line(ev: Event) -> str:
    def short(v: Any) -> str:
        s = json.dumps(jsonable(v), separators=(",", ":"))
        return s if len(s) <= 60 else s[:57] + "..."
    body = " ".join(f"{k}={short(v)}" for k, v in ev.body.items())
    return f"#{ev.seq} {ev.type} {body} (by {ev.causation or ev.source})".replace("  ", " ")


# the events a log reader should see (foxglove.Log WARNING): something was refused, lapsed or ended early
WARNING_TYPES = frozenset(f.TYPE for f in (EpisodeRejected, RequestExpired, ClaimExpired, UserDisabled,
                                           RequestCancelled))


def event_level(ev: Event) -> int:
    return WARNING if ev.type in WARNING_TYPES else INFO


def write_events(events: Iterable[Event], service: str, out: Path,
                 on_event: Callable[[Event], None] | None = None) -> int:
    """Writes events as one Foxglove MCAP file: `/<stream>` (fleet.Event, JSON) and `/log` (foxglove.Log)."""
    redact = _redactor(service)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    n = 0
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="openbot-fleet export")
        event_schema = w.register_schema("fleet.Event", "jsonschema", EVENT_SCHEMA)
        log_channel = w.register_channel(LOG_TOPIC, "json", w.register_schema("foxglove.Log", "jsonschema",
                                                                               LOG_SCHEMA))
        channels: dict[str, int] = {}
        for ev in events:
            ev = redact(ev)
            topic = f"/{ev.stream}"
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "json", event_schema)
            seq = ev.seq & 0xFFFFFFFF
            w.add_message(channels[topic], ev.time_ns, json.dumps(jsonable(ev.to_dict())).encode(), ev.time_ns, seq)
            w.add_message(log_channel, ev.time_ns, json.dumps(log_msg(ev.time_ns, event_level(ev), event_line(ev),
                                                                      ev.stream)).encode(), ev.time_ns, seq)
            n += 1
            if on_event:
                on_event(ev)
        w.add_metadata("export", {"service": service, "events": str(n)})
        w.finish()
    got = _counts(tmp)
    if sum(v for k, v in got.items() if k != LOG_TOPIC) != n or got.get(LOG_TOPIC, 0) != n:
        raise FleetError("internal", f"{out} reads back with {got} messages per channel, expected {n} events; "
                         "the disk may be full")
    tmp.replace(out)
    return n


def export_journal(data: Path, service: str, out: Path, on_event: Callable[[Event], None] | None = None) -> int:
    journal = Path(data) / service / "journal"
    if not journal.is_dir() or not any(journal.glob("*.mcap")):
        raise FleetError("not_found", f"no journal under {journal}; name a service that keeps one "
                         f"({', '.join(sorted(p.parent.name for p in Path(data).glob('*/journal'))) or 'none here'})")
    return write_events(read_events(journal), service, out, on_event)
