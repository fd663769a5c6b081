"""The registry's stream (`registry`): policy and perception versions, and which one is live."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from contracts.event import Fact, Stream

KINDS = ("control", "perception")


@dataclass(frozen=True, slots=True)
class VersionPublished(Fact):
    TYPE: ClassVar[str] = "version.published"
    version: str  # "<kind>-v<n>"
    kind: str
    sha: str  # the ONNX model's blob
    size: int
    spec: dict[str, Any]  # inputs and outputs: {name: {shape, dtype, doc}}
    parent: str  # the version it was trained from ("" for none)
    episodes: int  # fleet episodes it was trained on
    steps: int  # environment steps it was trained on
    figures: dict[str, float]  # its evaluation figures (success_rate, spl, ...)
    note: str


@dataclass(frozen=True, slots=True)
class VersionPromoted(Fact):
    TYPE: ClassVar[str] = "version.promoted"
    version: str
    kind: str


@dataclass(frozen=True, slots=True)
class VersionRolledBack(Fact):
    TYPE: ClassVar[str] = "version.rolled_back"
    WIRE: ClassVar[dict[str, str]] = {"previous": "from"}
    kind: str
    version: str  # live again
    previous: str  # the version it replaces (`from` on the wire)


LIVE_FACTS = (VersionPromoted, VersionRolledBack)  # those that change the live version
REGISTRY = Stream("registry", "registry", (VersionPublished, *LIVE_FACTS),
                  doc="policy and perception versions, and the live one per kind")
