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

from bus.domain import Answer, Command, CommandSpec, Decision, Draft, ServiceDomain, dispatch
from bus.envelope import Event
from bus.errors import FleetError
from bus.schema import Field, in_range
from contracts.event import Fact
from contracts.learner import CHANGES, LEARNER, EpisodeLearned, RequestOpened, VersionTrained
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


def _learn(s: LearnerState, c: Command) -> Decision:
    learned = EpisodeLearned(**c.body)
    if learned.sha in s.learned:
        return Answer({"duplicate": True, **s.learned[learned.sha].to_body()})
    return [Draft.of(learned)]


def _trained(s: LearnerState, c: Command) -> Decision:
    trained = VersionTrained(**c.body)
    if any(v.version == trained.version for v in s.versions):
        raise FleetError("conflict", f"version {trained.version!r} is recorded already")
    return [Draft.of(trained)]


def _opened(s: LearnerState, c: Command) -> Decision:
    opened = RequestOpened(**c.body)
    if s.request == opened:
        return Answer(opened.to_body())
    return [Draft.of(opened)]


def _status(s: LearnerState, c: Command) -> Decision:
    return Answer(status(s))


_HANDLERS: dict[str, Callable[[LearnerState, Command], Decision]] = {
    "learn": _learn, "trained": _trained, "opened": _opened, "status": _status,
}


def decide(s: LearnerState, c: Command) -> Decision:
    return _HANDLERS[c.name](s, c)


def answer(s: LearnerState, f: Fact, ev: Event) -> Any:
    return ev.body


def _figures(v: dict) -> str | None:
    ok = all(isinstance(k, str) and isinstance(x, int | float) and not isinstance(x, bool) for k, x in v.items())
    return None if ok else "must be {name: number}"


def _scale(v: list) -> str | None:
    ok = len(v) == 2 and all(isinstance(x, int | float) and not isinstance(x, bool) and 0 < x <= 1 for x in v)
    return None if ok else "must be [left, right], each in (0, 1]"


SHA = Field(str, max_len=64, check=lambda v: None if len(v) == 64 else "must be a sha256 (64 hex digits)")
COUNT = Field(int, check=in_range(0, 10**12))
NAME = Field(str, max_len=128)
COMMANDS: dict[str, CommandSpec] = {
    "learn": CommandSpec({"sha": SHA, "gateway_seq": COUNT, "user": NAME, "robot": NAME, "policy_version": NAME,
                          "stop_reason": NAME, "steps": COUNT, "transitions": COUNT,
                          "wheel_ratio": Field(float, required=False, check=lambda v: None if 0 < v < 100 else
                                               "must be a gain ratio in (0, 100)")}),
    "trained": CommandSpec({"version": NAME, "parent": Field(str, max_len=128, required=False, default=""),
                            "episodes": COUNT, "transitions": COUNT, "updates": COUNT,
                            "figures": Field(dict, check=_figures), "promoted": Field(bool),
                            "change": Field(str, required=False, default="trained",
                                            check=lambda v: None if v in CHANGES else f"must be one of {CHANGES}"),
                            "wheel_scale": Field(list, required=False, default=[1.0, 1.0], check=_scale)}),
    "opened": CommandSpec({"request_id": NAME, "policy_version": NAME}),
    "status": CommandSpec({}),
}


DOMAIN = ServiceDomain(STREAM, LearnerState, LEARNER.decode, apply, decide, answer, COMMANDS)
