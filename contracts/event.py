"""Events as typed facts: each event type is a small frozen dataclass, each stream a registry of them,
and this module the one codec between a fact and the envelope's `body` (a msgpack map on the wire).

    fact.to_body()            the body its writer journals (the keys and values the wire always had)
    STREAM.decode(event)      the typed fact of one event, validated; a FleetError("invalid") naming
                              the stream, the seq and the field when it is unknown or malformed
    STREAM.read(event, *cls)  the fact when the event is one of those types, else None (a reader of
                              some of another stream's events); `decode_as` when it can be no other

Validation (types, required fields; an int where a float is declared is taken, a bool for an int
is not) is msgspec's, in C: rebuilding a state from a long journal decodes every event. Fields the
body does not name take their defaults: events written before a field existed, and the gateway's
secret fields, which are journalled but never published (bus.service.redact_fields).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar, TypeVar

import msgspec

from bus.envelope import Event
from bus.errors import FleetError

F = TypeVar("F", bound="Fact")


class MalformedEvent(FleetError, ValueError):
    """An event this code cannot read (its type unknown, a field missing or of the wrong type).
    A ValueError too: that is what the folds raised on an unknown type before they were typed."""


@dataclass(frozen=True, slots=True)
class Fact:
    """The body of one event type. Subclasses are frozen dataclasses that set TYPE."""

    TYPE: ClassVar[str] = ""
    # attribute -> body key, where the key is no Python name (`from`)
    WIRE: ClassVar[Mapping[str, str]] = {}
    # fields written only when they differ from their default: their writer has always left them out then
    SPARSE: ClassVar[frozenset[str]] = frozenset()

    def to_body(self) -> dict[str, Any]:
        return _codec(type(self)).encode(self)

    @classmethod
    def from_body(cls: type[F], body: Any, where: str = "") -> F:
        """The fact of a body met outside an event (an answer that carries one); `where` names it."""
        try:
            return _codec(cls).decode(body)  # type: ignore[return-value]
        except msgspec.ValidationError as e:
            raise _malformed(where or f"a {cls.TYPE} body", cls, str(e)) from None


@dataclass(frozen=True)
class _Codec:
    """How one Fact class is written: (attribute, body key, default when sparse) per field."""

    cls: type[Fact]
    names: tuple[tuple[str, str, Any], ...]
    from_wire: Mapping[str, str]  # body key -> attribute, for the keys WIRE renames

    def encode(self, fact: Fact) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for attr, key, sparse in self.names:
            value = getattr(fact, attr)
            if sparse is _DENSE or value != sparse:
                out[key] = value
        return out

    def decode(self, body: Any) -> Fact:
        if self.from_wire and isinstance(body, dict):
            body = {self.from_wire.get(k, k): v for k, v in body.items()}
        # strict is msgspec's default; passing it as a keyword doubles the call's cost (msgspec 0.19)
        return _convert(body, self.cls)


_convert = msgspec.convert
_DENSE = object()
_CODECS: dict[type[Fact], _Codec] = {}


def _codec(cls: type[Fact]) -> _Codec:
    c = _CODECS.get(cls)
    if c is None:
        names = []
        for f in fields(cls):
            sparse: Any = _DENSE
            if f.name in cls.SPARSE:
                sparse = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[misc]
            names.append((f.name, cls.WIRE.get(f.name, f.name), sparse))
        c = _CODECS[cls] = _Codec(cls, tuple(names), {v: k for k, v in cls.WIRE.items()})
    return c


_AT = re.compile(r"at `\$\.([^`.\[]+)")
_MISSING_FIELD = re.compile(r"missing required field `([^`]+)`")


@dataclass(frozen=True)
class Stream:
    """One stream's event types, each named by its TYPE; `writer` is the service that writes it."""

    name: str
    writer: str
    facts: tuple[type[Fact], ...]
    doc: str = ""
    types: Mapping[str, type[Fact]] = field(init=False, repr=False)
    _decoders: Mapping[str, Callable[[Any], Fact]] = field(init=False, repr=False)  # type -> its codec's decode

    def __post_init__(self) -> None:
        types = {cls.TYPE: cls for cls in self.facts}
        if len(types) != len(self.facts) or "" in types:
            raise ValueError(f"stream {self.name}: every fact needs its own TYPE")
        object.__setattr__(self, "types", types)
        object.__setattr__(self, "_decoders", {t: _codec(cls).decode for t, cls in types.items()})

    def decode(self, ev: Event) -> Fact:
        # the path of every event a fold reads: one lookup, one call into msgspec
        decode = self._decoders.get(ev.type)
        if decode is None:
            raise MalformedEvent("invalid", f"{self.name} event {ev.seq} has the unknown type {ev.type!r}; "
                                 f"this code knows {sorted(self.types)}", {"type": "unknown"})
        try:
            return decode(ev.body)
        except msgspec.ValidationError as e:
            raise _malformed(f"{self.name} event {ev.seq} ({ev.type})", self.types[ev.type], str(e)) from None

    def decode_as(self, ev: Event, cls: type[F]) -> F:
        """The fact of an event that must be of type `cls` (a follower asked for those alone)."""
        if ev.type != cls.TYPE:
            raise MalformedEvent("invalid", f"{self.name} event {ev.seq} is a {ev.type}, not a {cls.TYPE}",
                                 {"type": f"must be {cls.TYPE}"})
        return self.decode(ev)  # type: ignore[return-value]

    def read(self, ev: Event, *classes: type[F]) -> F | None:
        """The fact of `ev` if it is one of `classes` (validated like `decode`), else None."""
        for cls in classes:
            if ev.type == cls.TYPE:
                return self.decode(ev)  # type: ignore[return-value]
        return None


def _malformed(where: str, cls: type[Fact], message: str) -> MalformedEvent:
    """msgspec's message ("Expected `int`, got `str` - at `$.steps`") as one named field."""
    missing = _MISSING_FIELD.search(message)
    at = missing or _AT.search(message)
    attr = at.group(1) if at else "body"
    key = cls.WIRE.get(attr, attr)
    detail = "missing" if missing else message.split(" - at ")[0]
    return MalformedEvent("invalid", f"{where} has a malformed body: {key}: {detail}", {key: detail})
