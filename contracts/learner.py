"""The learner's stream (`learner`): the fleet episodes it learned from, the versions it trained, its request."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from contracts.event import Fact, Stream

CHANGES = ("trained", "recalibrated")  # what a version changed from its parent: the actor, or the wheel scale


@dataclass(frozen=True, slots=True)
class EpisodeLearned(Fact):
    """An accepted fleet episode is in the replay buffer (transitions 0: nothing to learn, e.g. teleop)."""

    TYPE: ClassVar[str] = "episode.learned"
    sha: str
    gateway_seq: int  # where the learner's reading of the gateway stands
    user: str
    robot: str
    policy_version: str
    stop_reason: str
    steps: int
    transitions: int
    wheel_ratio: float | None = None  # its motors' left / right gain; None: not measured (or an older event)


@dataclass(frozen=True, slots=True)
class VersionTrained(Fact):
    """A policy published to the registry, with its held-out figures: fine-tuned (`change` "trained")
    or the live one with the fleet's new wheel scale ("recalibrated")."""

    TYPE: ClassVar[str] = "version.trained"
    version: str
    parent: str
    episodes: int
    transitions: int
    updates: int
    figures: dict[str, float]
    promoted: bool
    change: str = "trained"
    wheel_scale: list[float] | None = None  # [left, right]; None in events older than the wheel scale

    @property
    def scale(self) -> tuple[float, float]:
        left, right = self.wheel_scale or (1.0, 1.0)
        return left, right

    @property
    def made(self) -> str:
        """How the version was made: its `change`, or "shipped" for the learner's first (no parent:
        the pretrained policy it started from, not its own work)."""
        return self.change if self.parent else "shipped"


@dataclass(frozen=True, slots=True)
class RequestOpened(Fact):
    """The request the learner keeps open for the fleet."""

    TYPE: ClassVar[str] = "request.opened"
    request_id: str
    policy_version: str


LEARNER = Stream("learner", "learner", (EpisodeLearned, VersionTrained, RequestOpened),
                 doc="the fleet episodes learned from, the versions trained, the request kept open")


def change_of(version: VersionTrained | Mapping[str, Any]) -> str:
    """`VersionTrained.made` of a fact, or of a body (the learner's status answers carry them)."""
    v = version if isinstance(version, VersionTrained) else VersionTrained.from_body(version)
    return v.made
