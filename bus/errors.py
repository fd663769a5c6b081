"""Errors that cross the bus: each carries a machine-readable code, what went wrong and what to do."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class FleetError(Exception):
    """An error answered to a command or raised to a caller.

    `code` is stable (scripts match on it), `message` says what went wrong and what to do,
    `fields` names each malformed field with its own message.
    """

    code: str
    message: str
    fields: dict[str, str] = field(default_factory=dict)

    def __str__(self) -> str:
        detail = "; ".join(f"{k}: {v}" for k, v in self.fields.items())
        return f"{self.code}: {self.message}" + (f" ({detail})" if detail else "")

    def to_dict(self) -> dict[str, Any]:
        return {"code": self.code, "message": self.message, "fields": dict(self.fields)}

    @classmethod
    def from_dict(cls, d: Any) -> FleetError:
        if not isinstance(d, dict):
            return cls("bad_reply", f"the error reply is not a map: {d!r}")
        return cls(str(d.get("code", "error")), str(d.get("message", "")), dict(d.get("fields") or {}))


def invalid(message: str, fields: dict[str, str] | None = None) -> FleetError:
    return FleetError("invalid", message, fields or {})
