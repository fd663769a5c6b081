"""Declarative schemas for event and command bodies, validated field by field.

A schema is a mapping name -> Field; `validate` returns the cleaned body or raises one
FleetError("invalid") that names every malformed field at once.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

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
