"""Following another service's stream: each of its events once, in seq order, from where the consumer stands.

A consumer of a stream (the learner and the labeler of the gateway's, the dashboard of several) keeps
the last seq it has applied in its own fold (ARCHITECTURE.md, "Events"), so `position` is a function
that reads it there: a restarted consumer goes on where its journal ends, and there is no second copy
to drift from it. The follower reads `<prefix>/journal/<stream>?after=<seq>` page by page (up to 5,000
events each, with the journal's `last_seq`) to its end, hands each new event to `handle`, then waits.

Live events only wake it: the journal, not the sample, is what it hands on, so an event heard early (one
before it was lost) makes it read the hole from the journal, and an event heard twice changes nothing.
A live subscription can miss events (a router reload, docs/bus.md), and a lost last event has no later
one to reveal it: so it reads the journal's tail every `resync_s` anyway.

Zenoh's callbacks only set an Event; every query runs on the follower's own thread.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Literal

import zenoh

from bus import client, keys
from bus.envelope import Event
from bus.errors import FleetError

RESYNC_S = 10.0  # the journal's tail is read this often, live events heard or not
RETRY_S = 2.0  # the first wait after a failure; it doubles up to MAX_RETRY_S
MAX_RETRY_S = 10.0
TIMEOUT_S = 10.0  # one page's read

log = logging.getLogger(__name__)


class JournalUnreadable(FleetError):
    """The followed journal could not be read: nobody answered, or its answer is not a page."""


@dataclass(eq=False)
class Follower:
    """Hands `handle` each event of `stream` after `position()`, once and in seq order, until `stop`.

    `position`: the last seq the consumer has applied, read from its own fold. An event the consumer
    passes over without recording it (a type it does not fold, or one it had already) does not move that
    position, so the follower also remembers the last event it passed, and reads after the later of the
    two. `types`: the event types handed on, and whose live events wake it (others are passed over); all
    of them when empty. `handler_errors`: what an exception from `handle` does in `run`: "raise" ends
    `run` with it; "retry" logs it and hands the same event again after the retry wait (as after a
    journal read that failed), so that one failing event holds back the ones after it.
    """

    session: zenoh.Session
    stream: str
    handle: Callable[[Event], None]
    position: Callable[[], int]
    types: tuple[str, ...] = ()
    stop: threading.Event = field(default_factory=threading.Event)
    handler_errors: Literal["raise", "retry"] = "raise"
    resync_s: float = RESYNC_S
    retry_s: float = RETRY_S
    max_retry_s: float = MAX_RETRY_S
    timeout_s: float = TIMEOUT_S
    name: str = "follower"  # in log lines and the thread's name
    _passed: int = field(default=0, init=False)  # the last event passed over (handed on or not)
    _wake: threading.Event = field(default_factory=threading.Event, init=False)
    _thread: threading.Thread | None = field(default=None, init=False)

    def after(self) -> int:
        """The seq the next journal read starts after."""
        return max(self.position(), self._passed)

    def catch_up(self) -> int:
        """Reads the journal to its end, handing each new event to `handle`; returns how many it handed.
        Raises JournalUnreadable when a page cannot be read, and whatever `handle` raises. For a consumer
        that schedules its own reads (the dashboard); `run` is the loop for the others."""
        handed = 0
        for ev in self._new_events():
            self.handle(ev)
            handed += 1
        return handed

    def _new_events(self) -> Iterator[Event]:
        """The events to hand on, page by page to the journal's end. An event counts as passed only once
        the next one is asked for: one whose handling raised is read again."""
        while not self.stop.is_set():
            after = self.after()
            events, last_seq = self._page(after)
            for ev in events:
                if self.stop.is_set():
                    return
                if ev.seq <= self.after():
                    continue  # applied already: a page read twice, or a consumer that got ahead by itself
                if not self.types or ev.type in self.types:
                    yield ev
                self._passed = ev.seq
            # an empty page, the end, or a page that moved nothing (a journal answering below `after`)
            if not events or self.after() >= last_seq or self.after() == after:
                return

    def _page(self, after: int) -> tuple[list[Event], int]:
        try:
            page = client.call(self.session, keys.journal_after(self.stream, after), timeout=self.timeout_s)
            return [Event.from_dict(d) for d in page["events"]], int(page["last_seq"])
        except FleetError as e:
            raise JournalUnreadable(e.code, e.message, e.fields) from e
        except (KeyError, TypeError, ValueError) as e:
            raise JournalUnreadable("undecodable", f"the {self.stream} journal answered a page that is not "
                                    f"{{events, last_seq}}: {type(e).__name__}: {e}") from e

    def run(self) -> None:
        """Follows until `stop` (or `close`): catches up at once, then on each live event of `types` and
        every `resync_s`. A failed read, or a failed `handle` with handler_errors "retry", is tried again
        after `retry_s`, doubling up to `max_retry_s`, or at the next live event (its writer is back)."""
        live = [keys.event(self.stream, t) for t in self.types] or [keys.events_of(self.stream)]
        subscribers = [self.session.declare_subscriber(k, lambda _: self._wake.set()) for k in live]
        try:
            self._wake.set()  # catch up at once
            failures = 0
            while not self.stop.is_set():
                wait = self.resync_s if not failures else min(self.max_retry_s, self.retry_s * 2 ** (failures - 1))
                woken = self._wake.wait(wait)
                self._wake.clear()
                if self.stop.is_set():
                    return
                first = self.after()
                try:
                    handed = self.catch_up()
                except JournalUnreadable as e:
                    failures += 1
                    log.info("%s: cannot read the %s journal after seq %d yet: %s", self.name, self.stream,
                             self.after(), e)
                    continue
                except Exception as e:
                    if self.handler_errors == "raise":
                        raise
                    failures += 1
                    if isinstance(e, FleetError):
                        log.info("%s: cannot handle the %s event after seq %d yet: %s", self.name, self.stream,
                                 self.after(), e)
                    else:
                        log.exception("%s: handling %s events after seq %d failed; retrying", self.name,
                                      self.stream, self.after())
                    continue
                failures = 0
                if handed and not woken:
                    # Nothing announced these: the live subscription did not hear them (docs/bus.md).
                    log.warning("%s: the %s journal had events %d-%d that no live event announced: caught up",
                                self.name, self.stream, first + 1, self.after())
        finally:
            for s in subscribers:
                s.undeclare()

    def start(self) -> Follower:
        """`run` on a thread of its own (daemon: a process that exits does not wait for it)."""
        self._thread = threading.Thread(target=self.run, name=f"{self.name}-follow", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 10.0) -> None:
        """Stops it, and waits up to `timeout_s` for the thread `start` made (a `handle` under way finishes)."""
        self.stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("%s: still handling a %s event after %.0f s; left to the process's exit",
                            self.name, self.stream, timeout_s)
