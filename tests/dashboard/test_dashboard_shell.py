"""The dashboard's journal reads against a bus that answers nothing (a session whose queries get no
reply, as when no queryable matches): a stream whose writer is offline is asked once, then again
when its token appears; a hole behind an offline writer is asked about every RETRY_S at most, not
on every pass of the worker loop. Against journals that answer: every tail is read each RESYNC_S."""

import threading
import time

from bus import codec, keys
from bus.envelope import Event
from fleet.testing import wait_until
from services.dashboard import web
from services.dashboard.shell import RETRY_S, Dashboard, Heard
from services.dashboard.view import STREAMS, presence


class SilentSession:
    def __init__(self):
        self.asked: list[str] = []

    def get(self, key, **_):
        self.asked.append(key)
        return []


def dashboard() -> tuple[Dashboard, SilentSession]:
    session = SilentSession()
    return Dashboard(session, web.Hub(), threading.Event()), session  # type: ignore[arg-type]


def token(service: str) -> Heard:
    return Heard(live_key=keys.live("service", service), alive=True)


def test_an_offline_writers_stream_is_read_again_when_its_token_appears():
    d, session = dashboard()
    d._catch_up("learner")
    assert "learner" not in d._stale and len(session.asked) == 1
    d._handle(token("learner"))
    assert "learner" in d._stale and "learner" not in d._retry_at


def test_an_online_writer_that_does_not_answer_is_asked_again_after_retry_s():
    d, _ = dashboard()
    presence(d.view, "service", "gateway", True, 0)
    d._catch_up("gateway")
    assert "gateway" in d._stale and 0 < d._retry_at["gateway"] - time.monotonic() <= RETRY_S


def test_a_hole_behind_an_offline_writer_is_not_asked_about_on_every_pass():
    d, session = dashboard()
    # learner event 2 arrives, 1 never did: a hole, and its writer is gone
    d.inbox.put(Heard(raw=codec.pack(Event("learner", 2, "request.opened", 0, "learner", "c2", {}).to_dict())))
    worker = threading.Thread(target=d.run)
    worker.start()
    time.sleep(1.0)  # ~10 passes of the loop
    d.stop.set()
    worker.join(5)
    learner = [k for k in session.asked if k.startswith(keys.journal("learner"))]
    assert len(learner) == 1 and len(session.asked) == len(STREAMS), session.asked


class Reply:
    def __init__(self, body: dict):
        self.ok = type("Sample", (), {"payload": type("Bytes", (), {"to_bytes": lambda _: codec.pack(body)})()})()
        self.err = None


class JournalSession:
    """Answers each journal read with the events after `after` (as the services' journal queryable does)."""

    def __init__(self, events: dict[str, list[Event]]):
        self.events = events
        self.asked: list[str] = []

    def get(self, key, **_):
        self.asked.append(key)
        stream, after = key.removeprefix(keys.journal("")).split("?after=")
        evs = [e.to_dict() for e in self.events.get(stream, []) if e.seq > int(after)]
        return [Reply({"events": evs, "last_seq": len(self.events.get(stream, []))})]


def test_every_journal_is_read_each_resync_s_and_what_only_it_found_is_warned_of(monkeypatch, caplog):
    from services.dashboard import shell

    monkeypatch.setattr(shell, "RESYNC_S", 0.3)
    session = JournalSession({})
    d = Dashboard(session, web.Hub(), threading.Event())  # type: ignore[arg-type]
    worker = threading.Thread(target=d.run)
    worker.start()
    time.sleep(0.2)  # the first reads: nothing in any journal, no writer online
    session.events["gateway"] = [Event("gateway", i, "user.added", 0, "gateway", f"c{i}", {"name": f"u{i}"})
                                 for i in (1, 2)]
    wait_until(lambda: d.view.seq["gateway"] == 2, 5, "the resync to read the gateway's journal")
    d.stop.set()
    worker.join(5)
    assert all(sum(k.startswith(keys.journal(s)) for k in session.asked) >= 2 for s in STREAMS), session.asked
    assert "the gateway journal had events 1-2 that this dashboard had not heard" in caplog.text
