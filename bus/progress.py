"""Progress bars for long work: tqdm, redrawn as usual on a terminal, and on a redirected stream (a
log file, CI) one line every 30 s instead of a carriage-return redraw several times a second."""

from __future__ import annotations

import sys
from typing import Any, TextIO

from tqdm import tqdm

REDIRECTED_INTERVAL_S = 30.0


def bar(*, file: TextIO | None = None, **kwargs: Any) -> tqdm:
    stream = file or sys.stderr
    if not (hasattr(stream, "isatty") and stream.isatty()):
        kwargs.setdefault("mininterval", REDIRECTED_INTERVAL_S)
        kwargs.setdefault("maxinterval", REDIRECTED_INTERVAL_S)  # tqdm's monitor thread redraws at this
        kwargs.setdefault("ascii", True)  # block characters are noise in a log file
    return tqdm(file=stream, **kwargs)
