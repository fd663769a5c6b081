"""The public policy keys as robots use them: the live version of each kind, and models by hash."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import zenoh

from bus import client, codec, keys
from bus.blobs import sha256
from bus.errors import FleetError


def live(session: zenoh.Session, kind: str = "control", timeout: float = 5.0) -> dict[str, Any]:
    """The live version's description: {version, kind, sha, spec, parent, figures, ...}."""
    return client.call(session, keys.public("live", kind), timeout=timeout)


def fetch_model(session: zenoh.Session, sha: str, timeout: float = 30.0) -> bytes:
    """The ONNX bytes of a published version, checked against its hash."""
    data = client.fetch(session, keys.public("model", sha), timeout=timeout)
    if sha256(data) != sha:
        raise FleetError("corrupt", f"model {sha} arrived damaged; fetch it again")
    return data


def watch_live(session: zenoh.Session, kind: str, on_version: Callable[[dict[str, Any]], None]) -> Any:
    """Calls on_version(description) on each promotion or rollback, in real time.

    The callback runs on a Zenoh thread: it must not call Zenoh (hand the work to your own thread).
    Keep the returned subscriber alive as long as you watch.
    """
    return session.declare_subscriber(keys.public("live", kind),
                                      lambda sample: on_version(codec.unpack(sample.payload.to_bytes())))
