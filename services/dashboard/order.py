"""Puts each followed stream's events into the view in seq order, each once.

Live samples can arrive twice (a journal page overlapping live delivery) or early (one was lost
while the router reloaded, or while this process was starting): an early event waits here until
the hole before it is filled from the writer's journal. No I/O: the shell asks `holes` which
journals to read and offers what they answer.
"""

from __future__ import annotations

from bus.envelope import Event
from services.dashboard.view import View, apply

MAX_PENDING = 20_000  # early events held per stream; beyond that the journal fill brings them again


class Reorder:
    def __init__(self, max_pending: int = MAX_PENDING):
        self.max_pending = max_pending
        self.pending: dict[str, dict[int, Event]] = {}

    def offer(self, view: View, ev: Event) -> bool:
        """Applies `ev` (and the held events it unblocks) if it is next; returns whether the view changed."""
        last = view.seq.get(ev.stream)
        if last is None or ev.seq <= last:
            return False  # not a followed stream, or a duplicate
        held = self.pending.setdefault(ev.stream, {})
        if ev.seq > last + 1:
            if len(held) < self.max_pending:
                held.setdefault(ev.seq, ev)
            return False
        apply(view, ev)
        while (nxt := held.pop(view.seq[ev.stream] + 1, None)) is not None:
            apply(view, nxt)
        for seq in [s for s in held if s <= view.seq[ev.stream]]:
            del held[seq]
        return True

    def holes(self, view: View) -> dict[str, int]:
        """Streams with events held behind a hole -> the seq to read their journal after."""
        return {stream: view.seq[stream] for stream, held in self.pending.items() if held}
