"""What every benchmark under bench/ ends with: its figures written as JSON and printed as the
last line (the line a script reads)."""

from __future__ import annotations

import json
from pathlib import Path


def emit(result: dict, out: Path) -> int:
    """Write `result` to `out` (indented JSON) and print it as one line; the script's exit code."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result))
    return 0
