"""The learner's stream (`learner`): the fleet episodes it learned from, the versions it trained, its
request; and its commands (`<prefix>/cmd/learner/...`, which its own threads submit)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from bus.schema import CommandBody, in_range, param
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


# ---- commands: each the body of the event it records, with the limits of its fields --------------

def _sha(v: str) -> str | None:
    return None if len(v) == 64 else "must be a sha256 (64 hex digits)"


def _ratio(v: float) -> str | None:
    return None if 0 < v < 100 else "must be a gain ratio in (0, 100)"


def _figures(v: dict) -> str | None:
    ok = all(isinstance(k, str) and isinstance(x, int | float) and not isinstance(x, bool) for k, x in v.items())
    return None if ok else "must be {name: number}"


def _scale(v: list) -> str | None:
    ok = len(v) == 2 and all(isinstance(x, int | float) and not isinstance(x, bool) and 0 < x <= 1 for x in v)
    return None if ok else "must be [left, right], each in (0, 1]"


def _change(v: str) -> str | None:
    return None if v in CHANGES else f"must be one of {CHANGES}"


_COUNT = in_range(0, 10**12)
_NAME_LEN = 128


@dataclass(frozen=True, slots=True, kw_only=True)
class Learn(CommandBody):
    """episode.learned"""

    NAME: ClassVar[str] = "learn"
    sha: str = param(max_len=64, check=_sha)
    gateway_seq: int = param(check=_COUNT)
    user: str = param(max_len=_NAME_LEN)
    robot: str = param(max_len=_NAME_LEN)
    policy_version: str = param(max_len=_NAME_LEN)
    stop_reason: str = param(max_len=_NAME_LEN)
    steps: int = param(check=_COUNT)
    transitions: int = param(check=_COUNT)
    wheel_ratio: float | None = param(None, check=_ratio)


@dataclass(frozen=True, slots=True, kw_only=True)
class RecordTrained(CommandBody):
    """version.trained (the version is published to the registry already)"""

    NAME: ClassVar[str] = "trained"
    version: str = param(max_len=_NAME_LEN)
    parent: str = param("", max_len=_NAME_LEN)
    episodes: int = param(check=_COUNT)
    transitions: int = param(check=_COUNT)
    updates: int = param(check=_COUNT)
    figures: dict[str, float] = param(check=_figures)
    promoted: bool
    change: str = param("trained", check=_change)
    wheel_scale: list[float] = param(default_factory=lambda: [1.0, 1.0], check=_scale)


@dataclass(frozen=True, slots=True, kw_only=True)
class RecordOpened(CommandBody):
    """request.opened (the gateway has the request already)"""

    NAME: ClassVar[str] = "opened"
    request_id: str = param(max_len=_NAME_LEN)
    policy_version: str = param(max_len=_NAME_LEN)


@dataclass(frozen=True, slots=True, kw_only=True)
class LearnerStatus(CommandBody):
    NAME: ClassVar[str] = "status"
