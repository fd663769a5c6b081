"""The registry's functional core: versions (ONNX blob, spec, lineage, figures) and the live one per kind."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from bus.domain import Answer, Command, CommandSpec, Decision, Draft, ServiceDomain, commands, dispatch
from bus.envelope import Event
from bus.errors import FleetError
from contracts.registry import (
    REGISTRY,
    ListVersions,
    LiveVersions,
    PromoteVersion,
    PublishVersion,
    RollBack,
    ShowVersion,
    VersionPromoted,
    VersionPublished,
    VersionRolledBack,
)

STREAM = REGISTRY.name
MAX_MODEL_BYTES = 64 << 20


@dataclass(frozen=True, slots=True)
class Version(VersionPublished):
    """A published version as the registry keeps it: the fact, and when it was published."""

    created_ns: int = 0


@dataclass
class RegistryState:
    versions: dict[str, Version] = field(default_factory=dict)
    live: dict[str, str] = field(default_factory=dict)  # kind -> version
    promotions: dict[str, list[str]] = field(default_factory=dict)  # kind -> live versions, oldest first

    def count(self, kind: str) -> int:
        return sum(v.kind == kind for v in self.versions.values())


def _published(s: RegistryState, f: VersionPublished, ev: Event) -> None:
    s.versions[f.version] = Version(**{x.name: getattr(f, x.name) for x in fields(f)}, created_ns=ev.time_ns)


def _promoted(s: RegistryState, f: VersionPromoted, ev: Event) -> None:
    s.live[f.kind] = f.version
    s.promotions.setdefault(f.kind, []).append(f.version)


def _rolled_back(s: RegistryState, f: VersionRolledBack, ev: Event) -> None:
    s.live[f.kind] = f.version
    s.promotions[f.kind] = s.promotions[f.kind][:-1]


apply = dispatch({
    VersionPublished: _published, VersionPromoted: _promoted, VersionRolledBack: _rolled_back,
})


def describe(s: RegistryState, v: Version) -> dict[str, Any]:
    return {**asdict(v), "live": s.live.get(v.kind) == v.version}


def answer(s: RegistryState, f: VersionPublished | VersionPromoted | VersionRolledBack, ev: Event) -> Any:
    return describe(s, s.versions[f.version])


def _version(s: RegistryState, name: str) -> Version:
    v = s.versions.get(name)
    if v is None:
        raise FleetError("not_found", f"no version {name!r}; `fleet policy list` shows them")
    return v


def _publish(s: RegistryState, c: Command[PublishVersion]) -> Decision:
    b = c.body
    if b.parent and b.parent not in s.versions:
        raise FleetError("invalid", "the parent version is unknown", {"parent": f"no version {b.parent!r}"})
    version = f"{b.kind}-v{s.count(b.kind) + 1}"
    published = Draft.of(VersionPublished(version, b.kind, b.sha, b.size, b.spec, b.parent, b.episodes, b.steps,
                                          b.figures, b.note))
    promoted = Draft.of(VersionPromoted(version, b.kind))
    return [published, promoted] if b.promote else [published]


def _promote(s: RegistryState, c: Command[PromoteVersion]) -> Decision:
    v = _version(s, c.body.version)
    if s.live.get(v.kind) == v.version:
        return Answer(describe(s, v))
    return [Draft.of(VersionPromoted(v.version, v.kind))]


def _rollback(s: RegistryState, c: Command[RollBack]) -> Decision:
    kind = c.body.kind
    history = s.promotions.get(kind, [])
    if len(history) < 2:
        raise FleetError("nothing_to_roll_back", f"{kind} has had {len(history)} live version(s); "
                         "promote a version instead")
    return [Draft.of(VersionRolledBack(kind, history[-2], previous=history[-1]))]


def _list(s: RegistryState, c: Command[ListVersions]) -> Decision:
    return Answer([describe(s, v) for v in s.versions.values() if c.body.kind in ("", v.kind)])


def _show(s: RegistryState, c: Command[ShowVersion]) -> Decision:
    return Answer(describe(s, _version(s, c.body.version)))


def _live(s: RegistryState, c: Command[LiveVersions]) -> Decision:
    return Answer({k: describe(s, s.versions[v]) for k, v in s.live.items()})


_HANDLERS: dict[str, Callable[[RegistryState, Command[Any]], Decision]] = {
    "publish": _publish, "promote": _promote, "rollback": _rollback, "list": _list, "show": _show, "live": _live,
}


def decide(s: RegistryState, c: Command[Any]) -> Decision:
    return _HANDLERS[c.name](s, c)


COMMANDS: dict[str, CommandSpec] = commands(
    CommandSpec(PublishVersion, max_bytes=MAX_MODEL_BYTES, bulk_field="model"), PromoteVersion, RollBack,
    ListVersions, ShowVersion, LiveVersions)


DOMAIN = ServiceDomain(STREAM, RegistryState, REGISTRY.decode, apply, decide, answer, COMMANDS)
