"""Declarative schemas for event and command bodies, validated field by field.

A schema is a mapping name -> Field; `validate` returns the cleaned body or raises one
FleetError("invalid") that names every malformed field at once.

A command's body is a `CommandBody`: a frozen, typed dataclass in its stream's contract module
(contracts/), its NAME the command's. Its schema is derived from its fields: the type from the
annotation, required unless the field has a default, and the rest of `Field` (max_len, check) from
`param(...)` in the field's metadata. Fields marked `prepared(...)` are no part of the wire: the
service's prepare step fills them in (`dataclasses.replace`) before decide.
"""

from __future__ import annotations

import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, fields
from dataclasses import field as dataclass_field
from typing import Any, ClassVar, Self

from bus.errors import invalid

_TYPE_NAMES = {str: "a string", int: "an integer", float: "a number", bool: "a boolean",
               list: "a list", dict: "a map", bytes: "bytes"}


@dataclass(frozen=True)
class Field:
    type: type
    required: bool = True
    default: Any = None
    check: Callable[[Any], str | None] | None = None  # returns a message when the value is wrong
    max_len: int | None = None

    def error(self, value: Any) -> str | None:
        t = self.type
        ok = isinstance(value, t) and not (t in (int, float) and isinstance(value, bool))
        if t is float and isinstance(value, int) and not isinstance(value, bool):
            ok = True
        if not ok:
            return f"must be {_TYPE_NAMES.get(t, t.__name__)}, got {type(value).__name__}"
        if self.max_len is not None and len(value) > self.max_len:
            return f"longer than {self.max_len}"
        return self.check(value) if self.check else None


Schema = Mapping[str, Field]


def validate(schema: Schema, body: Any, what: str) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise invalid(f"{what} must be a map, got {type(body).__name__}")
    errors: dict[str, str] = {}
    out: dict[str, Any] = {}
    for name, f in schema.items():
        if name not in body or body[name] is None:
            if f.required:
                errors[name] = "missing"
            else:
                out[name] = f.default
            continue
        msg = f.error(body[name])
        if msg:
            errors[name] = msg
        else:
            out[name] = float(body[name]) if f.type is float else body[name]
    for name in body:
        if name not in schema:
            errors[str(name)] = "unknown field"
    if errors:
        raise invalid(f"{what} {SCHEMA_MESSAGE}", errors)
    return out


SCHEMA_MESSAGE = "has malformed fields; fix them and send again"


# Reusable checks.
def in_range(lo: float, hi: float) -> Callable[[Any], str | None]:
    return lambda v: None if lo <= v <= hi else f"must be in [{lo}, {hi}]"


def one_of(*values: str) -> Callable[[Any], str | None]:
    return lambda v: None if v in values else f"must be one of {', '.join(values)}"


def list_of(t: type, max_items: int) -> Callable[[Any], str | None]:
    def check(v: list) -> str | None:
        if len(v) > max_items:
            return f"more than {max_items} items"
        bad = [i for i, x in enumerate(v) if not isinstance(x, t)]
        return f"items {bad[:5]} must be {_TYPE_NAMES.get(t, t.__name__)}" if bad else None

    return check


# ---- command bodies ----------------------------------------------------------------------------

_PREPARED = "prepared"


def param(default: Any = MISSING, *, default_factory: Callable[[], Any] | Any = MISSING,
          check: Callable[[Any], str | None] | None = None, max_len: int | None = None) -> Any:
    """A command field with its checks (Field's max_len and check); a default makes it optional."""
    return dataclass_field(default=default, default_factory=default_factory,
                           metadata={"check": check, "max_len": max_len})


def prepared(default: Any = MISSING, *, default_factory: Callable[[], Any] | Any = MISSING) -> Any:
    """A field that the service's prepare step sets (a password's hash, a stored blob's sha): never
    sent, so no part of the schema; its default stands until prepare replaces it."""
    return dataclass_field(default=default, default_factory=default_factory, metadata={_PREPARED: True})


@dataclass(frozen=True, slots=True, kw_only=True)
class CommandBody:
    """The body of one command. Subclasses are frozen, slotted, kw_only dataclasses that set NAME;
    kw_only so that the fields keep the order the schema (and its error messages) always had."""

    NAME: ClassVar[str] = ""

    @classmethod
    def schema(cls) -> Schema:
        s = _SCHEMAS.get(cls)
        if s is None:
            s = _SCHEMAS[cls] = _schema_of(cls)
        return s

    @classmethod
    def parse(cls, body: Any, what: str) -> Self:
        """The typed body of a wire body, validated against the schema (one FleetError naming every
        malformed field)."""
        return cls(**validate(cls.schema(), body, what))

    def to_body(self) -> dict[str, Any]:
        """The body as a client sends it (no prepared fields)."""
        return {name: getattr(self, name) for name in self.schema()}


_SCHEMAS: dict[type[CommandBody], Schema] = {}


def _wire_type(hint: Any) -> type:
    """The type a field's annotation asks of the wire value: `list[str]` a list, `float | None` a float."""
    if typing.get_origin(hint) in (types.UnionType, typing.Union):
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    return typing.get_origin(hint) or hint


def _schema_of(cls: type[CommandBody]) -> Schema:
    hints = typing.get_type_hints(cls)
    out: dict[str, Field] = {}
    for f in fields(cls):
        if f.metadata.get(_PREPARED):
            continue
        required = f.default is MISSING and f.default_factory is MISSING
        # a default_factory's value is made once: validate hands the same default to every body, as
        # the schemas written by hand did
        default = None if required else f.default if f.default is not MISSING else f.default_factory()
        out[f.name] = Field(_wire_type(hints[f.name]), required=required, default=default,
                            check=f.metadata.get("check"), max_len=f.metadata.get("max_len"))
    return out
