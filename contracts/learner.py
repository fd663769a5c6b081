"""The learner's stream (`learner`): what its events say."""

from __future__ import annotations

from typing import Any


def change_of(version: dict[str, Any]) -> str:
    """How a `version.trained` body's version was made: its `change`, or "shipped" for the learner's
    first (no parent: the pretrained policy it started from, not its own work)."""
    return str(version.get("change", "trained")) if version.get("parent") else "shipped"
