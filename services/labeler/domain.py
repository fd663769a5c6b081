"""The labeler's functional core: labelled episodes, the gateway seq they follow, and data sets.

Its events (stream `labeler`) are contracts/labeler.py's: episode.labeled (an accepted episode's
frames were labelled), episode.skipped (not labelled, and why), dataset.created (a frozen, named set
of labelled episodes).

The labeler follows the gateway's stream: `gateway_seq` is the seq of the `episode.accepted` event
each episode came from, so the state knows how far it has followed (the largest one), and a
restart re-reads the gateway's journal from there. An episode is labelled once: a second
`label.record` for it answers the first.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from bus.domain import Answer, Command, CommandSpec, Decision, Draft, ServiceDomain, commands, dispatch
from bus.envelope import Event
from bus.errors import FleetError
from contracts.gateway import GATEWAY
from contracts.labeler import (
    LABELER,
    CreateDataset,
    DatasetCreated,
    EpisodeLabeled,
    EpisodeSkipped,
    LabelerStatus,
    Labelled,
    ListDatasets,
    ListLabelled,
    RecordLabels,
    ShowDataset,
    SkipLabels,
)

STREAM = LABELER.name
FOLLOWS = GATEWAY.name


@dataclass
class LabeledEpisode:
    sha: str  # the recording's blob (the gateway's)
    user: str
    robot: str
    request_id: str
    gateway_seq: int
    status: str  # labeled | skipped
    labels: str = ""  # the label blob's sha ("" when skipped)
    frames: int = 0
    depth: str = ""  # recorded | monocular
    floor_fraction: float = 0.0  # mean fraction of floor pixels per frame
    boundary_mean: float = 0.0  # mean boundary row, px
    reason: str = ""
    time_ns: int = 0


@dataclass
class Dataset:
    name: str
    episodes: list[str]
    frames: int
    note: str
    created_ns: int


@dataclass
class LabelerState:
    episodes: dict[str, LabeledEpisode] = field(default_factory=dict)
    gateway_seq: int = 0  # the last gateway event handled
    datasets: dict[str, Dataset] = field(default_factory=dict)

    def labeled(self) -> list[LabeledEpisode]:
        return [e for e in self.episodes.values() if e.status == "labeled"]


def _labeled(s: LabelerState, f: EpisodeLabeled, ev: Event) -> None:
    s.episodes[f.sha] = LabeledEpisode(f.sha, f.user, f.robot, f.request_id, f.gateway_seq, "labeled", f.labels,
                                       f.frames, f.depth, f.floor_fraction, f.boundary_mean, time_ns=ev.time_ns)
    s.gateway_seq = max(s.gateway_seq, f.gateway_seq)


def _skipped(s: LabelerState, f: EpisodeSkipped, ev: Event) -> None:
    s.episodes[f.sha] = LabeledEpisode(f.sha, f.user, f.robot, f.request_id, f.gateway_seq, "skipped",
                                       reason=f.reason, time_ns=ev.time_ns)
    s.gateway_seq = max(s.gateway_seq, f.gateway_seq)


def _dataset(s: LabelerState, f: DatasetCreated, ev: Event) -> None:
    s.datasets[f.name] = Dataset(f.name, list(f.episodes), f.frames, f.note, ev.time_ns)


apply = dispatch({
    EpisodeLabeled: _labeled, EpisodeSkipped: _skipped, DatasetCreated: _dataset,
})


def episode_json(e: LabeledEpisode) -> dict[str, Any]:
    return asdict(e)


def dataset_json(s: LabelerState, d: Dataset, with_episodes: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {"name": d.name, "episodes": len(d.episodes), "frames": d.frames, "note": d.note,
                           "created_ns": d.created_ns,
                           "users": sorted({s.episodes[e].user for e in d.episodes})}
    if with_episodes:
        out["items"] = [{"recording": e, "labels": s.episodes[e].labels, "frames": s.episodes[e].frames,
                         "user": s.episodes[e].user} for e in d.episodes]
    return out


def _all(s: LabelerState) -> Dataset:
    """The live set: every labelled episode so far, in the order they were labelled."""
    eps = s.labeled()
    return Dataset("all", [e.sha for e in eps], sum(e.frames for e in eps), "every labelled episode (live)",
                   max((e.time_ns for e in eps), default=0))


def answer(s: LabelerState, f: Labelled | DatasetCreated, ev: Event) -> Any:
    if isinstance(f, DatasetCreated):
        return dataset_json(s, s.datasets[f.name])
    return episode_json(s.episodes[f.sha])


def _record(s: LabelerState, c: Command[RecordLabels] | Command[SkipLabels]) -> Decision:
    b = c.body
    known = s.episodes.get(b.sha)
    if known is not None:
        return Answer(episode_json(known))
    if isinstance(b, RecordLabels):
        return [Draft.of(EpisodeLabeled(b.sha, b.user, b.robot, b.request_id, b.gateway_seq, b.labels, b.frames,
                                        b.depth, b.floor_fraction, b.boundary_mean))]
    return [Draft.of(EpisodeSkipped(b.sha, b.user, b.robot, b.request_id, b.gateway_seq, b.reason))]


def _dataset_create(s: LabelerState, c: Command[CreateDataset]) -> Decision:
    b = c.body
    name = b.name or f"labels-v{len(s.datasets) + 1}"
    if name in s.datasets or name == "all":
        raise FleetError("exists", f"a data set {name!r} exists; pick another name")
    eps = [e for e in s.labeled() if not b.users or e.user in b.users]
    if not eps:
        raise FleetError("empty", "no labelled episodes to put in a data set yet"
                         + (f" from users {b.users}" if b.users else ""))
    return [Draft.of(DatasetCreated(name, [e.sha for e in eps], sum(e.frames for e in eps), b.note))]


def _datasets(s: LabelerState, c: Command[ListDatasets]) -> Decision:
    return Answer([dataset_json(s, d) for d in [_all(s), *s.datasets.values()]])


def _dataset_show(s: LabelerState, c: Command[ShowDataset]) -> Decision:
    name = c.body.name
    d = _all(s) if name == "all" else s.datasets.get(name)
    if d is None:
        raise FleetError("not_found", f"no data set {name!r}; `datasets` lists them")
    return Answer(dataset_json(s, d, with_episodes=True))


def _episodes(s: LabelerState, c: Command[ListLabelled]) -> Decision:
    u = c.body.user
    return Answer([episode_json(e) for e in s.episodes.values() if u in ("", e.user)])


def _status(s: LabelerState, c: Command[LabelerStatus]) -> Decision:
    eps = s.labeled()
    return Answer({"gateway_seq": s.gateway_seq, "labeled": len(eps), "skipped": len(s.episodes) - len(eps),
                   "frames": sum(e.frames for e in eps), "datasets": len(s.datasets)})


_HANDLERS: dict[str, Callable[[LabelerState, Command[Any]], Decision]] = {
    "label.record": _record, "label.skip": _record, "dataset.create": _dataset_create, "datasets": _datasets,
    "dataset.show": _dataset_show, "episodes": _episodes, "status": _status,
}


def decide(s: LabelerState, c: Command[Any]) -> Decision:
    return _HANDLERS[c.name](s, c)


COMMANDS: dict[str, CommandSpec] = commands(
    RecordLabels, SkipLabels, CreateDataset, ListDatasets, ShowDataset, ListLabelled, LabelerStatus)


DOMAIN = ServiceDomain(STREAM, LabelerState, LABELER.decode, apply, decide, answer, COMMANDS)
