"""The dashboard's journal reads against a bus that answers nothing (a session whose queries get no
reply, as when no queryable matches): a stream whose writer is offline is asked once, then again
when its token appears; a hole behind an offline writer is asked about every RETRY_S at most, not
on every pass of the worker loop."""

import threading
import time

from fleet import codec, keys
from fleet.envelope import Event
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
