"""The dashboard process: follows the gateway, registry and learner streams and presence, serves the page.

One worker thread owns the view. Zenoh callbacks only enqueue; the worker folds what they heard,
reads journals (backfill at start, holes in seq, a writer that came back) with `session.get`, and
hands each new snapshot to the web side (`web.Hub`), at most every PUSH_S.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from bus import codec, keys
from bus.envelope import Event
from bus.errors import FleetError
from bus.follower import Follower, JournalUnreadable
from bus.runner import exit_for_restart, setup_logging
from bus.session import close_session, open_session
from bus.site import Site, default_data_dir
from bus.watchdog import Watchdog
from services.dashboard import web
from services.dashboard.order import Reorder
from services.dashboard.view import STREAMS, View, presence, snapshot

NAME = "dashboard"
DEFAULT_PORT = 8765
PUSH_S = 0.2  # snapshots to the page at most this often (a burst of events is one push)
# Read every journal's tail this often anyway, its writer seen online or not: a lost last event has no
# later one to show the hole, and a subscription or presence the router lost shows nothing at all.
RESYNC_S = 10.0
JOURNAL_TIMEOUT_S = 5.0
RETRY_S = 2.0  # after a journal read that failed
MAX_EVENT_BYTES = 1 << 20
STALL_S = 60.0  # a worker turn takes at most a few journal pages (JOURNAL_TIMEOUT_S each): longer is stuck

log = logging.getLogger(NAME)


@dataclass
class Heard:
    """What a Zenoh callback hands to the worker: an event sample, or a liveliness change."""

    raw: bytes | None = None  # a packed event
    live_key: str = ""
    alive: bool = False


class Dashboard:
    def __init__(self, session: zenoh.Session, hub: web.Hub, stop: threading.Event):
        self.session = session
        self.hub = hub
        self.view = View()
        self.order = Reorder()
        self.inbox: queue.Queue[Heard] = queue.Queue()
        self.stop = stop
        self._declared: list[Any] = []  # subscribers and the token, undeclared on close
        self._stale = set(STREAMS)  # streams whose journal tail to read next
        self._resyncing: set[str] = set()  # of those, the ones read only because RESYNC_S passed
        self._retry_at: dict[str, float] = {}  # stream -> no journal read before (after a failed one)
        self._dirty = True
        # The journal reads, one follower per stream from the seq the view has applied. This worker
        # decides when each reads (above), and offers the live samples itself: they come through `inbox`.
        self.followers = {stream: Follower(session, stream, self._offer, lambda s=stream: self.view.seq[s],
                                           stop=stop, timeout_s=JOURNAL_TIMEOUT_S, name=NAME)
                          for stream in STREAMS}

    def start(self) -> None:
        """Subscribes before the first journal read, so that nothing published in between is missed."""
        for stream in STREAMS:
            self._declared.append(self.session.declare_subscriber(
                keys.events_of(stream), lambda s: self.inbox.put(Heard(raw=s.payload.to_bytes()))))
        live = keys.live_all()
        self._declared.append(self.session.liveliness().declare_subscriber(live, self._hear_live, history=True))
        self._declared.append(self.session.liveliness().declare_token(keys.live("service", NAME)))
        for r in self.session.liveliness().get(live, timeout=2):
            if r.ok is not None:
                self.inbox.put(Heard(live_key=str(r.ok.key_expr), alive=True))

    def _hear_live(self, s: zenoh.Sample) -> None:
        self.inbox.put(Heard(live_key=str(s.key_expr), alive=s.kind == zenoh.SampleKind.PUT))

    def run(self, beat: Callable[[], None] = lambda: None) -> None:
        """The worker loop, `beat` at each turn; returns when `stop` is set."""
        next_resync = time.monotonic() + RESYNC_S
        last_push = 0.0
        while not self.stop.is_set():
            beat()
            try:
                item: Heard | None = self.inbox.get(timeout=0.1)
            except queue.Empty:
                item = None
            while item is not None:
                self._handle(item)
                try:
                    item = self.inbox.get_nowait()
                except queue.Empty:
                    item = None
            self._stale |= set(self.order.holes(self.view))
            if time.monotonic() >= next_resync:
                next_resync = time.monotonic() + RESYNC_S
                self._resyncing = set(STREAMS) - self._stale
                self._stale |= set(STREAMS)
            now = time.monotonic()
            for stream in sorted(self._stale):
                if now >= self._retry_at.get(stream, 0.0):
                    self._catch_up(stream)
            if self._dirty and time.monotonic() - last_push >= PUSH_S:
                self.hub.publish(json.dumps(snapshot(self.view), separators=(",", ":")).encode())
                self._dirty = False
                last_push = time.monotonic()

    def _handle(self, item: Heard) -> None:
        if item.raw is not None:
            try:
                ev = Event.from_dict(codec.unpack(item.raw, max_bytes=MAX_EVENT_BYTES))
            except (FleetError, ValueError, TypeError) as e:
                log.warning("dropped an event sample that does not decode: %s", e)
                return
            self._offer(ev)
            return
        kind, ident = keys.live_of(item.live_key) or ("", "")
        presence(self.view, kind, ident, item.alive, time.time_ns())
        self._dirty = True
        if kind == "service" and item.alive and ident in STREAMS:
            self._stale.add(ident)  # a writer (re)appeared: it may have written while we could not hear it
            self._retry_at.pop(ident, None)

    def _offer(self, ev: Event) -> None:
        self._dirty |= self.order.offer(self.view, ev)

    def _catch_up(self, stream: str) -> None:
        """Reads the stream's journal after the last applied seq, page by page, to its end."""
        first = self.view.seq[stream]
        follower = self.followers[stream]
        try:
            follower.catch_up()
        except JournalUnreadable as e:
            self._retry_at[stream] = time.monotonic() + RETRY_S
            if stream in self.view.services:
                log.info("cannot read the %s journal after seq %d yet: %s", stream, follower.after(), e)
            else:
                # Its writer is not online (a site without a learner): its token's arrival brings us
                # back, rather than asking every RETRY_S until then (a hole still asks at that pace).
                self._stale.discard(stream)
            return
        self._stale.discard(stream)
        if stream in self._resyncing and self.view.seq[stream] > first:
            # Nothing showed these as missing: the subscription did not hear them (docs/bus.md).
            log.warning("the %s journal had events %d-%d that this dashboard had not heard: caught up",
                        stream, first + 1, self.view.seq[stream])
        self._resyncing.discard(stream)

    def close(self) -> None:
        self.stop.set()
        for d in self._declared:
            d.undeclare()


def write_url(site: Site, url: str) -> None:
    """<data>/run/dashboard.json: where the page is, for operators and tests (the port may have moved)."""
    site.dashboard_path.parent.mkdir(parents=True, exist_ok=True)
    site.dashboard_path.write_text(json.dumps({"url": url}))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=f"fleet service {NAME}")
    parser.add_argument("--data", type=Path, default=default_data_dir(), help="the site's data folder")
    parser.add_argument("--host", default="127.0.0.1",
                        help="the address the page is served on (it has no login: keep it on loopback)")
    # A string default goes through `type` too: a bad $FLEET_DASHBOARD_PORT is a usage error, not a traceback.
    parser.add_argument("--port", type=int, default=os.environ.get("FLEET_DASHBOARD_PORT", str(DEFAULT_PORT)),
                        help="the page's TCP port (default $FLEET_DASHBOARD_PORT or %(default)s)")
    args = parser.parse_args(argv)
    setup_logging(NAME)
    site = Site(args.data.resolve())
    try:
        bus = site.bus(NAME)
    except FleetError as e:
        log.error("%s", e)
        return 2
    hub = web.Hub()
    server = web.serve(hub, args.host, args.port)
    host, port = server.server_address[:2]
    url = f"http://{host}:{port}/"
    write_url(site, url)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = open_session(bus, persistent=True, stop=stop)  # waits for the router
    except FleetError:
        server.server_close()
        return 0 if stop.is_set() else 1
    dash = Dashboard(session, hub, stop)
    http = threading.Thread(target=server.serve_forever, name="http", daemon=True)
    watchdog = Watchdog(session, keys.probe(NAME), exit_for_restart, stall_s=STALL_S)
    try:
        dash.start()
        http.start()
        log.info("%s up: %s", NAME, url)
        watchdog.start()
        dash.run(watchdog.beat)
    finally:
        watchdog.close()
        dash.close()
        hub.close()
        if http.is_alive():
            server.shutdown()
        server.server_close()
        close_session(session)
    return 0
