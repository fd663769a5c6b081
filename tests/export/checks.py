"""Reading exports back: Foxglove's well-known schemas and the JSON Schemas embedded in an MCAP file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
from mcap.reader import make_reader

# The fields of Foxglove's well-known schemas that its panels read (foxglove/schemas, JSON flavour).
FOXGLOVE_FIELDS = {
    "foxglove.CompressedImage": {"timestamp", "frame_id", "data", "format"},
    "foxglove.RawImage": {"timestamp", "frame_id", "width", "height", "encoding", "step", "data"},
    "foxglove.PoseInFrame": {"timestamp", "frame_id", "pose"},
    "foxglove.Log": {"timestamp", "level", "message", "name", "file", "line"},
    "foxglove.FrameTransform": {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"},
}
# Foxglove's published JSON Schemas, copied from foxglove/schemas (schemas/jsonschema/, commit dd8b4f38)
PUBLISHED = Path(__file__).with_name("foxglove_schemas")


def read_checked(path: Path) -> dict[str, list[dict[str, Any]]]:
    """Every message of a JSON MCAP file, by topic, each checked against its channel's JSON Schema
    and, for Foxglove's schemas, for the fields Foxglove needs."""
    out: dict[str, list[dict[str, Any]]] = {}
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    with open(path, "rb") as f:
        for schema, ch, m in make_reader(f).iter_messages(log_time_order=True):
            assert ch.message_encoding == "json" and schema is not None and schema.encoding == "jsonschema"
            if schema.id not in validators:
                spec = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(spec)
                validators[schema.id] = jsonschema.Draft202012Validator(spec)
            msg = json.loads(m.data)
            validators[schema.id].validate(msg)
            if schema.name in FOXGLOVE_FIELDS:
                assert FOXGLOVE_FIELDS[schema.name] <= set(msg), (schema.name, sorted(msg))
                ts = msg["timestamp"]
                assert ts["sec"] * 10**9 + ts["nsec"] == m.log_time
            if schema.name == "foxglove.PoseInFrame":
                assert set(msg["pose"]) == {"position", "orientation"}
            if schema.name == "foxglove.FrameTransform":
                assert set(msg["translation"]) == set("xyz") and set(msg["rotation"]) == set("xyzw")
                assert abs(sum(v * v for v in msg["rotation"].values()) - 1) < 1e-9  # a unit quaternion
            out.setdefault(ch.topic, []).append(msg)
    return out


def schemas_of(path: Path) -> dict[str, str]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}


def assert_foxglove_opens(path: Path) -> dict[str, list[dict[str, Any]]]:
    """What Foxglove needs to open a JSON MCAP file and seek in it: a summary with chunk indexes,
    every channel with a `jsonschema` schema and the `json` message encoding, every message valid
    against its channel's schema, and Foxglove's own schemas exactly as it publishes them where a
    copy is here. Returns the messages by topic (read_checked)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None and summary.chunk_indexes
    for ch in summary.channels.values():
        assert ch.message_encoding == "json" and ch.schema_id in summary.schemas, ch.topic
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "jsonschema" and schema.name, ch.topic
        published = PUBLISHED / f"{schema.name.removeprefix('foxglove.')}.json"
        if schema.name.startswith("foxglove.") and published.exists():
            assert json.loads(schema.data) == json.loads(published.read_text()), schema.name
    return read_checked(path)
