"""bus.follower against a session that answers journal reads as a service's journal queryable does
(pages of at most PAGE events and `last_seq`) and lets the test fire live samples: catch-up over
several pages, events at or before the consumer's position skipped, a hole behind a live event read
from the journal, a lost live event found by the resync, failures retried, and a clean stop."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pytest

from bus import codec, keys
from bus.envelope import Event
from bus.errors import FleetError
from bus.follower import Follower, JournalUnreadable
from fleet.testing import wait_until

PAGE = 5


@dataclass
class Bytes:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class Sample:
    payload: Bytes


@dataclass
class Reply:
    ok: Sample | None
    err: Sample | None = None


@dataclass
class Subscriber:
    session: FakeSession
    key: str
    callback: Callable[[Any], None]

    def undeclare(self) -> None:
        self.session.subscribers.remove(self)


@dataclass
class FakeSession:
    """One stream's journal; `silent` reads get no reply (as when nobody serves the key)."""

    stream: str = "gateway"
    events: list[Event] = field(default_factory=list)
    asked: list[int] = field(default_factory=list)  # the `after` of each journal read
    silent: int = 0  # this many reads go unanswered
    overlap: int = 0  # pages start this many events before `after` (a page read twice, live and journal)
    subscribers: list[Subscriber] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def get(self, key: str, **_: Any) -> list[Reply]:
        base, _, after = key.partition("?after=")
        assert base == keys.journal(self.stream), key
        with self.lock:
            self.asked.append(int(after))
            if self.silent:
                self.silent -= 1
                return []
            page = [e.to_dict() for e in self.events if e.seq > int(after) - self.overlap][:PAGE]
            body = {"events": page, "last_seq": len(self.events)}
        return [Reply(Sample(Bytes(codec.pack(body))))]

    def declare_subscriber(self, key: str, callback: Callable[[Any], None]) -> Subscriber:
        s = Subscriber(self, key, callback)
        self.subscribers.append(s)
        return s

    def write(self, type_: str = "episode.accepted", live: bool = True) -> Event:
        """Appends an event to the journal and, if `live`, publishes it to the subscribers that match."""
        with self.lock:
            ev = Event(self.stream, len(self.events) + 1, type_, 0, self.stream, f"c{len(self.events) + 1}", {})
            self.events.append(ev)
        if live:
            for s in list(self.subscribers):
                if s.key in (keys.event(self.stream, type_), keys.events_of(self.stream)):
                    s.callback(Sample(Bytes(codec.pack(ev.to_dict()))))
        return ev


@dataclass
class Consumer:
    """A consumer whose position is in its own fold: the last seq it recorded."""

    seq: int = 0
    seen: list[int] = field(default_factory=list)
    fail: Callable[[Event], Exception | None] = lambda ev: None

    def handle(self, ev: Event) -> None:
        err = self.fail(ev)
        if err is not None:
            raise err
        self.seen.append(ev.seq)
        self.seq = ev.seq


def follower(session: FakeSession, consumer: Consumer, **kw: Any) -> Follower:
    return Follower(session, session.stream, consumer.handle, lambda: consumer.seq, retry_s=0.05, **kw)  # type: ignore[arg-type]


def journal(n: int, **kw: Any) -> FakeSession:
    s = FakeSession(**kw)
    for _ in range(n):
        s.write(live=False)
    return s


def test_catch_up_reads_page_after_page_to_the_end():
    session, consumer = journal(12), Consumer()
    assert follower(session, consumer).catch_up() == 12
    assert consumer.seen == list(range(1, 13)) and session.asked == [0, 5, 10]


def test_events_at_or_before_the_position_are_skipped():
    session, consumer = journal(8, overlap=3), Consumer(seq=6)
    f = follower(session, consumer)
    assert f.catch_up() == 2 and consumer.seen == [7, 8] and session.asked == [6]
    assert f.catch_up() == 0 and consumer.seen == [7, 8] and session.asked == [6, 8]


def test_events_of_other_types_are_passed_over_and_not_read_again():
    session, consumer = FakeSession(), Consumer()
    for t in ("user.added", "episode.accepted", "claim.granted", "claim.granted"):
        session.write(t, live=False)
    f = follower(session, consumer, types=("episode.accepted",))
    assert f.catch_up() == 1 and consumer.seen == [2]
    assert consumer.seq == 2 and f.after() == 4  # the fold says 2; events 3-4 were passed over
    assert f.catch_up() == 0 and session.asked == [0, 4]


def test_a_live_event_after_a_hole_has_the_hole_read_from_the_journal():
    session, consumer = journal(3), Consumer()
    f = follower(session, consumer, types=("episode.accepted",)).start()
    try:
        wait_until(lambda: consumer.seen == [1, 2, 3], 10, "the catch-up")
        session.write(live=False)
        session.write(live=False)  # 4 and 5 never heard live
        session.write()  # 6 heard
        wait_until(lambda: consumer.seen == [1, 2, 3, 4, 5, 6], 10, "events 4-6, in order")
    finally:
        f.close()


def test_the_resync_finds_an_event_the_subscription_missed(caplog):
    session, consumer = journal(2), Consumer()
    f = follower(session, consumer, resync_s=0.1).start()
    try:
        wait_until(lambda: consumer.seen == [1, 2], 10, "the catch-up")
        with caplog.at_level(logging.WARNING, logger="bus.follower"):
            session.write(live=False)
            wait_until(lambda: consumer.seen == [1, 2, 3], 10, "the resync to read event 3")
        assert "the gateway journal had events 3-3 that no live event announced" in caplog.text
    finally:
        f.close()


def test_a_journal_that_does_not_answer_is_asked_again():
    session, consumer = journal(2, silent=2), Consumer()
    f = follower(session, consumer, timeout_s=0.01)
    with pytest.raises(JournalUnreadable) as e:
        f.catch_up()
    assert e.value.code == "unavailable"
    f.start()
    try:
        wait_until(lambda: consumer.seen == [1, 2], 10, "the catch-up once the journal answers")
        assert session.asked == [0, 0, 0]
    finally:
        f.close()


def test_a_handler_that_fails_gets_the_same_event_again_or_ends_the_follower():
    fails = {2: 2}  # event 2 fails twice, then is handled

    def fail(ev: Event) -> Exception | None:
        if fails.get(ev.seq):
            fails[ev.seq] -= 1
            return FleetError("unavailable", "the recording's owner is busy") if fails[ev.seq] else RuntimeError("bug")
        return None

    session, consumer = journal(3), Consumer(fail=fail)
    f = follower(session, consumer, handler_errors="retry").start()
    try:
        wait_until(lambda: consumer.seen == [1, 2, 3], 10, "event 2 handled on the third try")
    finally:
        f.close()

    session, consumer = journal(3), Consumer(fail=lambda ev: RuntimeError("bug") if ev.seq == 2 else None)
    with pytest.raises(RuntimeError):
        follower(session, consumer).run()  # handler_errors "raise"
    assert consumer.seen == [1] and not session.subscribers


def test_close_stops_it_and_undeclares_its_subscribers():
    session, consumer = journal(1), Consumer()
    f = follower(session, consumer, types=("episode.accepted", "episode.rejected")).start()
    wait_until(lambda: consumer.seen == [1], 10, "the catch-up")
    assert sorted(s.key for s in session.subscribers) == [keys.event("gateway", "episode.accepted"),
                                                          keys.event("gateway", "episode.rejected")]
    f.close()
    assert f._thread is not None and not f._thread.is_alive() and not session.subscribers
    session.events.append(Event("gateway", 2, "episode.accepted", 0, "gateway", "c2", {}))
    assert f.catch_up() == 0 and consumer.seen == [1]  # stopped: reads nothing more
