"""The online learner's functional core: what it has learned from, and what it has made.

Its events (stream `learner`) are contracts/learner.py's: episode.learned (an accepted fleet
episode is in the replay buffer), version.trained (a policy it published to the registry, with its
held-out figures), request.opened (the request it keeps open for the fleet). The state keeps them
as facts; `status` answers their bodies.

The shell follows the gateway's journal from the last `gateway_seq`, so a restarted learner
continues where its journal ends and never learns an episode twice (`learn` of a known sha
answers `duplicate`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bus.domain import Answer, Command, CommandSpec, Decision, Draft, ServiceDomain, commands, dispatch
from bus.envelope import Event
from bus.errors import FleetError
from contracts.event import Fact
from contracts.learner import (
    LEARNER,
    EpisodeLearned,
    Learn,
    LearnerStatus,
    RecordOpened,
    RecordTrained,
    RequestOpened,
    VersionTrained,
)
from contracts.motors import fleet_ratio

STREAM = LEARNER.name


@dataclass
class LearnerState:
    gateway_seq: int = 0
    learned: dict[str, EpisodeLearned] = field(default_factory=dict)  # by recording sha
    versions: list[VersionTrained] = field(default_factory=list)  # in order
    request: RequestOpened | None = None  # the last one
    # Totals over `learned`, kept as each episode is applied: the shell's train thread reads them while
    # its worker applies events, and a sum over `learned` there could meet the dict changing size.
    transitions: int = 0
    episodes_with_transitions: int = 0  # those that gave transitions (teleop gives none): what publish_every counts
    # the motors' left / right gain of every learned episode that measured it, in learning order
    wheel_ratios: list[float] = field(default_factory=list)

    def since_last_version(self) -> int:
        """Episodes with transitions learned since the last trained version."""
        trained = [v for v in self.versions if v.change == "trained"]
        return self.episodes_with_transitions - (trained[-1].episodes if trained else 0)


def _episode_learned(s: LearnerState, f: EpisodeLearned, ev: Event) -> None:
    if f.sha not in s.learned:  # never journalled twice (`learn` of a known sha answers `duplicate`)
        s.transitions += f.transitions
        s.episodes_with_transitions += 1 if f.transitions else 0
        if f.wheel_ratio is not None:
            s.wheel_ratios.append(f.wheel_ratio)
    s.learned[f.sha] = f
    s.gateway_seq = max(s.gateway_seq, f.gateway_seq)


def _version_trained(s: LearnerState, f: VersionTrained, ev: Event) -> None:
    s.versions.append(f)


def _request_opened(s: LearnerState, f: RequestOpened, ev: Event) -> None:
    s.request = f


apply = dispatch({
    EpisodeLearned: _episode_learned, VersionTrained: _version_trained, RequestOpened: _request_opened,
})


def status(s: LearnerState) -> dict[str, Any]:
    live = next((v.version for v in reversed(s.versions) if v.promoted), None)
    return {"episodes": len(s.learned),
            "episodes_with_transitions": s.episodes_with_transitions,
            "transitions": s.transitions, "gateway_seq": s.gateway_seq,
            "versions": [v.to_body() for v in s.versions],
            "live": live, "request": s.request.to_body() if s.request else None,
            "wheel_ratio": fleet_ratio(s.wheel_ratios), "wheel_ratio_episodes": len(s.wheel_ratios)}


def _learn(s: LearnerState, c: Command[Learn]) -> Decision:
    learned = EpisodeLearned(**c.body.to_body())
    if learned.sha in s.learned:
        return Answer({"duplicate": True, **s.learned[learned.sha].to_body()})
    return [Draft.of(learned)]


def _trained(s: LearnerState, c: Command[RecordTrained]) -> Decision:
    trained = VersionTrained(**c.body.to_body())
    if any(v.version == trained.version for v in s.versions):
        raise FleetError("conflict", f"version {trained.version!r} is recorded already")
    return [Draft.of(trained)]


def _opened(s: LearnerState, c: Command[RecordOpened]) -> Decision:
    opened = RequestOpened(**c.body.to_body())
    if s.request == opened:
        return Answer(opened.to_body())
    return [Draft.of(opened)]


def _status(s: LearnerState, c: Command[LearnerStatus]) -> Decision:
    return Answer(status(s))


_HANDLERS: dict[str, Callable[[LearnerState, Command[Any]], Decision]] = {
    "learn": _learn, "trained": _trained, "opened": _opened, "status": _status,
}


def decide(s: LearnerState, c: Command[Any]) -> Decision:
    return _HANDLERS[c.name](s, c)


def answer(s: LearnerState, f: Fact, ev: Event) -> Any:
    return ev.body


COMMANDS: dict[str, CommandSpec] = commands(Learn, RecordTrained, RecordOpened, LearnerStatus)


DOMAIN = ServiceDomain(STREAM, LearnerState, LEARNER.decode, apply, decide, answer, COMMANDS)
