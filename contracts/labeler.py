"""The labeler's stream (`labeler`): floor labels of the gateway's accepted episodes, and data sets; and
its commands (`<prefix>/cmd/labeler/...`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from bus.schema import CommandBody, in_range, list_of, param
from contracts.event import Fact, Stream


@dataclass(frozen=True, slots=True)
class Labelled(Fact):
    """An accepted episode the labeler handled; `gateway_seq` is the seq of its episode.accepted."""

    sha: str  # the recording's blob (the gateway's)
    user: str
    robot: str
    request_id: str
    gateway_seq: int


@dataclass(frozen=True, slots=True)
class EpisodeLabeled(Labelled):
    TYPE: ClassVar[str] = "episode.labeled"
    labels: str  # the label blob (contracts/labels.py), served on fleet/blob/<sha>
    frames: int
    depth: str  # recorded | monocular
    floor_fraction: float  # mean fraction of floor pixels per frame
    boundary_mean: float  # mean boundary row, px


@dataclass(frozen=True, slots=True)
class EpisodeSkipped(Labelled):
    """Not labelled, and why (no camera frames, no depth and no monocular model, ...)."""

    TYPE: ClassVar[str] = "episode.skipped"
    reason: str


@dataclass(frozen=True, slots=True)
class DatasetCreated(Fact):
    """A frozen, named set of labelled episodes."""

    TYPE: ClassVar[str] = "dataset.created"
    name: str
    episodes: list[str]  # recording shas
    frames: int
    note: str


EPISODE_FACTS = (EpisodeLabeled, EpisodeSkipped)
LABELER = Stream("labeler", "labeler", (*EPISODE_FACTS, DatasetCreated),
                 doc="floor labels of accepted episodes, and labelled data sets")


# ---- commands ----------------------------------------------------------------------------------

def sha_check(v: str) -> str | None:
    return None if len(v) == 64 and all(c in "0123456789abcdef" for c in v) else \
        "must be a sha256 (64 lowercase hex digits)"


@dataclass(frozen=True, slots=True, kw_only=True)
class EpisodeOf(CommandBody):
    """The accepted episode a label.record or label.skip is about (the labeler's own commands: its
    follower thread submits them, a label.record once the label blob is durable)."""

    sha: str = param(check=sha_check)
    user: str = param(max_len=64)
    robot: str = param(max_len=64)
    request_id: str = param(max_len=64)
    gateway_seq: int = param(check=in_range(1, 2**62))


@dataclass(frozen=True, slots=True, kw_only=True)
class RecordLabels(EpisodeOf):
    NAME: ClassVar[str] = "label.record"
    labels: str = param(check=sha_check)
    frames: int = param(check=in_range(1, 10**7))
    depth: str = param(max_len=32)
    floor_fraction: float
    boundary_mean: float


@dataclass(frozen=True, slots=True, kw_only=True)
class SkipLabels(EpisodeOf):
    NAME: ClassVar[str] = "label.skip"
    reason: str = param(max_len=2000)


@dataclass(frozen=True, slots=True, kw_only=True)
class CreateDataset(CommandBody):
    NAME: ClassVar[str] = "dataset.create"
    name: str = param("", max_len=64)  # "": labels-v<n>
    users: list[str] = param(default_factory=list, check=list_of(str, 10_000))  # []: every user's episodes
    note: str = param("", max_len=2000)


@dataclass(frozen=True, slots=True, kw_only=True)
class ListDatasets(CommandBody):
    NAME: ClassVar[str] = "datasets"


@dataclass(frozen=True, slots=True, kw_only=True)
class ShowDataset(CommandBody):
    NAME: ClassVar[str] = "dataset.show"
    name: str = param(max_len=64)


@dataclass(frozen=True, slots=True, kw_only=True)
class ListLabelled(CommandBody):
    NAME: ClassVar[str] = "episodes"
    user: str = param("", max_len=64)  # "": every user's


@dataclass(frozen=True, slots=True, kw_only=True)
class LabelerStatus(CommandBody):
    NAME: ClassVar[str] = "status"
