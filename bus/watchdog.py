"""A bus session that has gone deaf, or a worker that has stopped turning, noticed. A service then
ends itself so that its supervisor starts it afresh: it exits DEAF_EXIT (75, EX_TEMPFAIL), which
`fleet up` restarts always (with or without --restart); a robot's link opens a new session.

Why: Zenoh (eclipse-zenoh 1.10.2) at times panics in the task that reads one link, in the router or
in a client; the link stays up, so the session never reconnects, and nothing it declared is heard
again (docs/bus.md). A session cannot tell from inside. So it asks the router, every PERIOD_S, for a
key nobody serves (a service's `keys.probe(name)`, a worker's `keys.user(u, "probe")`): the router
answers at once that no one has it (~0.3 ms), and a deaf link leaves the query to time out. MISSES
silent answers in a row, while the session still names a router (without one it is reconnecting by
itself), make it deaf. A restart is safe: every service is SIGKILL-safe, and a follower (the
dashboard) rebuilds its view from the journals.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import zenoh

from bus import client

DEAF_EXIT = 75
PERIOD_S = 2.0
TIMEOUT_S = 3.0
MISSES = 3

Outcome = Literal["answered", "silent", "offline", "busy"]


@dataclass(frozen=True)
class Probes:
    """What the probes have said so far: silent answers in a row while connected."""

    misses: int = 0

    def after(self, outcome: Outcome) -> Probes:
        """An answer or no router (the session reconnects by itself) starts the count again; a probe
        while the process sends bulk data says nothing (below Zenoh, the kernel's send buffer holds
        seconds of a slow link's data ahead of it: an 8 MB upload at 1 MB/s kept a probe 8 s) or
        while it receives it (the router's buffers, the same)."""
        if outcome == "busy":
            return self
        return Probes(self.misses + 1 if outcome == "silent" else 0)

    def deaf(self, limit: int = MISSES) -> bool:
        return self.misses >= limit


def stalled(last_beat: float, now: float, stall_s: float | None) -> bool:
    """A worker that has not beaten for `stall_s` (None: not watched) is stuck."""
    return stall_s is not None and now - last_beat > stall_s


class Watchdog:
    """Probes the session from its own thread; `beat()` from a worker loop that `stall_s` watches.
    On deafness or a stall it calls `on_fail(why)` (a process: `runner.exit_for_restart`), once."""

    def __init__(self, session: zenoh.Session, key: str, on_fail: Callable[[str], None],
                 stall_s: float | None = None, busy: Callable[[], bool] = client.bulk_in_flight,
                 period_s: float = PERIOD_S, timeout_s: float = TIMEOUT_S, misses: int = MISSES):
        self.session = session
        self.key = key
        self.stall_s = stall_s
        self.busy = busy  # True while the process moves bulk data (Probes.after)
        self.on_fail = on_fail
        self.period_s, self.timeout_s, self.misses = period_s, timeout_s, misses
        self.probes = Probes()
        self._last_beat = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="watchdog", daemon=True)

    def start(self) -> Watchdog:
        self._thread.start()
        return self

    def beat(self) -> None:
        self._last_beat = time.monotonic()

    def probe(self) -> Outcome:
        was_busy = self.busy()
        try:
            if not list(self.session.info.routers_zid()):
                return "offline"
            # ahead of bulk data in Zenoh's own queues (not in the kernel's: `busy`)
            replies = list(self.session.get(self.key, timeout=self.timeout_s, priority=zenoh.Priority.INTERACTIVE_HIGH,
                                            express=True))
        except zenoh.ZError:  # the session is closing
            return "offline"
        # Nobody serves the key: the router's "no one has it" is no reply at all; Zenoh's own
        # timeout is an error reply.
        if not any(r.err is not None for r in replies):
            return "answered"
        return "busy" if was_busy or self.busy() else "silent"

    def _watch(self) -> None:
        while not self._stop.wait(self.period_s):
            self.probes = self.probes.after(self.probe())
            if self.probes.deaf(self.misses):
                why = (f"the bus session is deaf: {self.probes.misses} probes of {self.key} in a row went "
                       f"unanswered for {self.timeout_s:g} s while connected to a router")
            elif stalled(self._last_beat, time.monotonic(), self.stall_s):
                why = f"the worker loop has not turned for {self.stall_s:g} s"
            else:
                continue
            if not self._stop.is_set():
                self.on_fail(why)
            return

    def close(self) -> None:
        self._stop.set()

