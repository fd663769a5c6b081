"""The registry's stream (`registry`): policy and perception versions, and which one is live; and its
commands (`<prefix>/cmd/registry/...`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from bus.schema import CommandBody, in_range, one_of, param, prepared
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


# ---- commands ----------------------------------------------------------------------------------

def _figures(v: dict) -> str | None:
    bad = [k for k, x in v.items() if not isinstance(k, str) or isinstance(x, bool) or not isinstance(x, int | float)]
    return f"not name -> number: {bad[:5]}" if bad else None


def _spec(v: dict) -> str | None:
    for part in ("inputs", "outputs"):
        if not isinstance(v.get(part), dict) or not v[part]:
            return f"needs {part}: {{name: {{shape, dtype}}}}"
    return None


@dataclass(frozen=True, slots=True, kw_only=True)
class PublishVersion(CommandBody):
    """A new version: its ONNX model (the bulk payload), which the shell's prepare step checks against
    the spec and stores, setting its sha and size (and dropping the bytes)."""

    NAME: ClassVar[str] = "publish"
    kind: str = param(check=one_of(*KINDS))
    model: bytes
    spec: dict[str, Any] = param(check=_spec)  # inputs and outputs: {name: {shape, dtype, doc}}
    parent: str = param("", max_len=64)  # the version it was trained from ("" for none)
    episodes: int = param(0, check=in_range(0, 10**9))
    steps: int = param(0, check=in_range(0, 10**12))
    figures: dict[str, float] = param(default_factory=dict, check=_figures)
    note: str = param("", max_len=2000)
    promote: bool = False  # live at once
    sha: str = prepared("")
    size: int = prepared(0)


@dataclass(frozen=True, slots=True, kw_only=True)
class NamedVersion(CommandBody):
    version: str = param(max_len=64)


@dataclass(frozen=True, slots=True, kw_only=True)
class PromoteVersion(NamedVersion):
    NAME: ClassVar[str] = "promote"


@dataclass(frozen=True, slots=True, kw_only=True)
class RollBack(CommandBody):
    """The kind's live version back to the one live before it."""

    NAME: ClassVar[str] = "rollback"
    kind: str = param(check=one_of(*KINDS))


@dataclass(frozen=True, slots=True, kw_only=True)
class ListVersions(CommandBody):
    NAME: ClassVar[str] = "list"
    kind: str = param("", check=one_of("", *KINDS))  # "": every kind


@dataclass(frozen=True, slots=True, kw_only=True)
class ShowVersion(NamedVersion):
    NAME: ClassVar[str] = "show"


@dataclass(frozen=True, slots=True, kw_only=True)
class LiveVersions(CommandBody):
    NAME: ClassVar[str] = "live"
