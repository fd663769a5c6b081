"""The online learner asks again until it is answered (a recording, a publish, a request), instead of stopping."""

import threading

import pytest

from bus.errors import FleetError
from services.learner.online import Stopped, persist


def test_silence_is_asked_again_until_the_recording_comes() -> None:
    answers = [FleetError("unavailable", "nobody answered"), FleetError("unavailable", "nobody answered"), b"mcap"]

    def fetch() -> bytes:
        a = answers.pop(0)
        if isinstance(a, Exception):
            raise a
        return a

    assert persist(fetch, threading.Event(), "a recording", first_wait_s=0.01) == b"mcap"
    assert answers == []


def test_other_errors_are_raised_and_a_stop_ends_the_asking() -> None:
    def refused() -> bytes:
        raise FleetError("forbidden", "not yours")

    with pytest.raises(FleetError, match="not yours"):
        persist(refused, threading.Event(), "a recording")

    def silent() -> bytes:
        raise FleetError("unavailable", "nobody answered")

    stop = threading.Event()
    stop.set()
    with pytest.raises(Stopped):
        persist(silent, stop, "a recording")
