"""What every benchmark under bench/ ends with: its figures written as JSON and printed as the
last line (the line a script reads); and `Clock`, the time spent in wrapped calls."""

from __future__ import annotations

import collections
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


class Clock:
    """Wall seconds spent in wrapped calls (`s`), and how many calls (`calls`), by name."""

    def __init__(self) -> None:
        self.s: collections.Counter[str] = collections.Counter()
        self.calls: collections.Counter[str] = collections.Counter()

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*a: Any, **kw: Any) -> Any:
            t = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self.s[name] += time.perf_counter() - t
                self.calls[name] += 1
        return timed


def emit(result: dict, out: Path) -> int:
    """Write `result` to `out` (indented JSON) and print it as one line; the script's exit code."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result))
    return 0
