"""The labeler's stream (`labeler`): floor labels of the gateway's accepted episodes, and data sets."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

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
