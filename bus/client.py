"""Calling commands over the bus: a Zenoh get to a queryable, answered ok or error."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import zenoh

from bus import codec, keys
from bus.errors import FleetError
from bus.service import new_command_id


def call(session: zenoh.Session, key: str, body: dict[str, Any] | None = None, command_id: str | None = None,
         timeout: float = 10.0, retry_s: float = 0.0, bulk: bytes | None = None) -> Any:
    """Sends one command and returns its result; raises FleetError for an error answer or silence.

    `bulk`: the bytes of a bulk command (an upload), sent as the payload with the envelope as the
    attachment. Silence is retried with the same command_id for `retry_s` (a router reload takes
    about a second): that is safe, since a repeated command returns the first answer. Each try waits
    `timeout`, so a retry happens only when `retry_s` exceeds it.
    """
    envelope = codec.pack({"command_id": command_id or new_command_id(), "body": body or {}})
    payload, attachment = (envelope, None) if bulk is None else (bulk, envelope)
    deadline = time.monotonic() + retry_s
    while True:
        started = time.monotonic()
        lost = ""
        for reply in session.get(key, payload=payload, attachment=attachment, timeout=timeout):
            if reply.ok is not None:
                return codec.unpack(reply.ok.payload.to_bytes(), max_bytes=1 << 31)
            err = _error_of(reply.err.payload.to_bytes())
            if err is not None:
                raise err
            lost = f" (Zenoh answered {reply.err.payload.to_bytes()[:60]!r}: its route went away mid-query)"
        if time.monotonic() >= deadline:
            waited = time.monotonic() - started
            if not lost and waited < 0.9 * timeout:
                lost = f" (it ended unanswered after {waited:.1f} s: nobody serves it, or the link under it closed)"
            raise FleetError("unavailable", f"nobody answered {key} within {timeout:g} s{lost}; "
                             "is the service up (`fleet status`), and may this user reach that key?")
        time.sleep(max(0.0, 0.2 - (time.monotonic() - started)))


def _error_of(payload: bytes) -> FleetError | None:
    """A service's error answer; None for Zenoh's own error replies (e.g. b"Timeout" when a route
    disappears mid-query), which are silence as far as retrying goes."""
    try:
        return FleetError.from_dict(codec.unpack(payload))
    except (FleetError, ValueError, TypeError, KeyError):
        return None


_bulk = 0  # this process's bulk transfers under way (uploads, blob and model fetches)
_bulk_lock = threading.Lock()


@contextmanager
def _bulk_transfer() -> Iterator[None]:
    global _bulk
    with _bulk_lock:
        _bulk += 1
    try:
        yield
    finally:
        with _bulk_lock:
            _bulk -= 1


def bulk_in_flight() -> bool:
    """Whether this process is sending or receiving bulk data now: on a slow link the kernel's buffers
    then hold seconds of it ahead of any small message (bus.watchdog does not judge its probes then)."""
    return _bulk > 0


def fetch(session: zenoh.Session, key: str, timeout: float = 30.0) -> bytes:
    """Gets raw bytes (a blob, a recording) from a queryable."""
    with _bulk_transfer():
        return _fetch(session, key, timeout)


def _fetch(session: zenoh.Session, key: str, timeout: float) -> bytes:
    for reply in session.get(key, timeout=timeout):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        raise _error_of(reply.err.payload.to_bytes()) or FleetError(
            "unavailable", f"{key}: the route went away mid-query (Zenoh: {reply.err.payload.to_bytes()[:60]!r})")
    raise FleetError("unavailable", f"nobody answered {key} within {timeout:g} s: nothing there, its owner "
                     "is down, or this user may not reach it")


def upload(session: zenoh.Session, user: str, claim_id: str, recording: bytes, **kw: Any) -> Any:
    """Uploads a recording on a claim; answered once the recording is durable at the gateway."""
    with _bulk_transfer():
        return call(session, keys.user_command(user, "upload"), {"claim_id": claim_id}, bulk=recording,
                    **{"timeout": 60.0, **kw})


def gateway(session: zenoh.Session, command: str, body: dict[str, Any] | None = None, **kw: Any) -> Any:
    return call(session, keys.command("gateway", command), body, **kw)


def as_user(session: zenoh.Session, user: str, command: str, body: dict[str, Any] | None = None,
            **kw: Any) -> Any:
    return call(session, keys.user_command(user, command), body, **kw)
