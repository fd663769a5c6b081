"""The event envelope {v, stream, seq, id, type, time_ns, source, causation, body}."""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from typing import Any

from bus.schema import Field, validate

VERSION = 1


@dataclass(frozen=True)
class Event:
    stream: str
    seq: int
    type: str
    time_ns: int
    source: str
    causation: str
    body: dict[str, Any]
    id: str = field(default_factory=lambda: uuid.uuid4().hex)
    v: int = VERSION

    def to_dict(self) -> dict[str, Any]:
        # Shallow on purpose (asdict deep-copies the body): the dict is packed at once, never changed.
        return {"v": self.v, "stream": self.stream, "seq": self.seq, "id": self.id, "type": self.type,
                "time_ns": self.time_ns, "source": self.source, "causation": self.causation, "body": self.body}

    @classmethod
    def from_dict(cls, d: Any) -> Event:
        return cls(**validate(ENVELOPE, d, "event envelope"))


ENVELOPE = {
    "v": Field(int, check=lambda v: None if v == VERSION else f"unsupported version {v}, expected {VERSION}"),
    "stream": Field(str, max_len=64),
    "seq": Field(int, check=lambda v: None if v >= 1 else "must be >= 1"),
    "id": Field(str, max_len=64),
    "type": Field(str, max_len=64),
    "time_ns": Field(int),
    "source": Field(str, max_len=128),
    "causation": Field(str, max_len=128),
    "body": Field(dict),
}
