"""The functional core's contract: a service is a pure fold plus pure command handlers.

    decode(event) -> fact                     the event's typed body (its stream's contract, contracts/)
    apply(state, fact, event) -> state        the only way state changes (replay and live alike)
    decide(state, command) -> [Draft] | Answer | raises FleetError
    answer(state, fact, event) -> reply       what the command that caused `event` (its last) answered

`decide` never changes state and never does I/O; the clock reaches it as `Command.now_ns`.
`apply` may update the state it is given in place and returns it (a fold that owns its
accumulator), so replaying a long journal does not copy the state per event. The fold decodes each
event once, for both `apply` and `answer`. A service declares one `ServiceDomain` of these.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from bus.envelope import Event
from bus.schema import CommandBody, Schema

S = TypeVar("S")
B = TypeVar("B", bound=CommandBody)


@dataclass(frozen=True)
class Command(Generic[B]):
    name: str
    command_id: str
    body: B  # its contract's typed body (a CommandBody of contracts/), validated
    user: str | None  # the authenticated worker for `<prefix>/user/<u>/cmd/...`; None for services
    now_ns: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Tick(CommandBody):
    """The clock's command, which the shell gives itself every `tick_s` (it has no body)."""

    NAME: ClassVar[str] = "tick"


class Body(Protocol):
    """A typed event body (contracts.event.Fact): its type name, and the body it is on the wire."""

    TYPE: ClassVar[str]

    def to_body(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Draft:
    """An event that decide wants; the shell gives it stream, seq, id, time and causation."""

    type: str
    body: dict[str, Any]

    @classmethod
    def of(cls, fact: Body) -> Draft:
        return cls(fact.TYPE, fact.to_body())


@dataclass(frozen=True)
class Answer:
    """A reply that changes nothing (queries, and repeats of something already done)."""

    result: Any


Decision = list[Draft] | Answer


@dataclass(frozen=True)
class CommandSpec:
    body: type[CommandBody]  # the command's contract: its NAME, its fields and their checks
    max_bytes: int = 1 << 16
    # Bulk bytes (an upload) travel as the query payload itself, the {command_id, body} envelope as
    # its attachment, and reach prepare as that field of the typed body: no msgpack copy of many megabytes.
    bulk_field: str | None = None
    # I/O a command needs before decide (e.g. storing an upload's blob); returns the command to decide.
    # Adds the body's prepared fields (dataclasses.replace), which the wire never carries.
    prepare: Callable[[Command[Any]], Command[Any]] | None = None

    @property
    def name(self) -> str:
        return self.body.NAME

    @property
    def schema(self) -> Schema:
        """The wire body's schema, derived from the body's fields (bus.schema.CommandBody)."""
        return self.body.schema()


def commands(*specs: CommandSpec | type[CommandBody]) -> dict[str, CommandSpec]:
    """A service's commands by name; a bare body class is a CommandSpec with the defaults."""
    out = [s if isinstance(s, CommandSpec) else CommandSpec(s) for s in specs]
    return {s.name: s for s in out}


@dataclass
class Notice:
    """A message that follows a durable event (e.g. a notification to a worker)."""

    key: str
    body: dict[str, Any]


@dataclass(frozen=True)
class ServiceDomain(Generic[S]):
    """What the shell runs for one service: its stream's fold, its command handlers and its commands."""

    stream: str
    initial: Callable[[], S]
    decode: Callable[[Event], Any]  # the stream's contract: an event's typed body, or a FleetError("invalid")
    apply: Callable[[S, Any, Event], S]
    decide: Callable[[S, Command[Any]], Decision]
    answer: Callable[[S, Any, Event], Any]
    service_commands: Mapping[str, CommandSpec] = field(default_factory=dict)  # `<prefix>/cmd/<service>/...`
    user_commands: Mapping[str, CommandSpec] = field(default_factory=dict)  # `<prefix>/user/<u>/cmd/...`
    secret_fields: tuple[str, ...] = ()  # event body fields kept in the journal but never published or shown

    def step(self, state: S, event: Event) -> S:
        """Applies one event (decoded here): the fold of one."""
        return self.apply(state, self.decode(event), event)

    def prepared(self, prepare: Mapping[str, Callable[[Command[Any]], Command[Any]]]) -> ServiceDomain[S]:
        """This domain with the shell's I/O step before decide for the commands it names (CommandSpec.prepare)."""
        def specs(commands: Mapping[str, CommandSpec]) -> dict[str, CommandSpec]:
            return {n: replace(c, prepare=prepare.get(n, c.prepare)) for n, c in commands.items()}

        return replace(self, service_commands=specs(self.service_commands), user_commands=specs(self.user_commands))


Domain = ServiceDomain


def dispatch(handlers: Mapping[type, Callable[[S, Any, Event], None]]) -> Callable[[S, Any, Event], S]:
    """An `apply` that hands each fact to the handler of its class; each updates the state in place."""
    def apply(state: S, fact: Any, event: Event) -> S:
        handlers[type(fact)](state, fact, event)
        return state

    return apply


@dataclass
class Folded(Generic[S]):
    """A state with the seq it has applied, and the answers of the commands that changed it."""

    state: S
    seq: int = 0
    answers: dict[str, Any] = field(default_factory=dict)  # causation -> answer


def causation(command: Command[Any]) -> str:
    """Names the command in its events: `<user>/<command_id>` for a worker's, so that one user's
    command id can never fetch another's answer (command ids have no `/`)."""
    return f"{command.user}/{command.command_id}" if command.user else command.command_id


def fold(domain: Domain[S], events: Any, start: Folded[S] | None = None) -> Folded[S]:
    """Replays events into a state, remembering each command's answer for idempotent repeats."""
    f = start or Folded(domain.initial())
    for ev in events:
        fact = domain.decode(ev)
        f.state = domain.apply(f.state, fact, ev)
        f.seq = ev.seq
        f.answers[ev.causation] = domain.answer(f.state, fact, ev)
    return f
