"""Operators: the worker's controller (keyboard or gamepad in real life) and a scripted one for tests."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path

from robots.app.episode import OperatorInput


@dataclass
class ScriptedOperator:
    """Plays `[(t_s, OperatorInput), ...]`: each input holds from its time (s after `begin`) to the next."""

    script: list[tuple[float, OperatorInput]]
    t0_ns: int | None = None

    def begin(self, now_ns: int) -> None:
        self.t0_ns = now_ns

    def read(self, now_ns: int) -> OperatorInput:
        if self.t0_ns is None:
            return OperatorInput()
        t = (now_ns - self.t0_ns) / 1e9
        current = OperatorInput()
        for at, inp in self.script:
            if t >= at:
                current = inp
        return current

    @classmethod
    def load(cls, path: Path | str) -> ScriptedOperator:
        """A JSON list of {"t": s, "deadman": bool, "left": x, "right": x, "stop": bool, ...}."""
        names = {f.name for f in fields(OperatorInput)}
        try:
            rows = json.loads(Path(path).read_text())
            return cls([(float(r["t"]), OperatorInput(**{k: v for k, v in r.items() if k in names}))
                        for r in rows])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"operator script {path}: {e}; expected a JSON list of "
                             '{"t": seconds, "left": -1..1, "right": -1..1, "deadman": bool, "stop": bool}') from e
