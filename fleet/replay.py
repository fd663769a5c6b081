"""The event log as a tool: rebuild a service's state offline, replay events onto a bus, record the bus.

- `rebuild`: folds a journal folder (read only: a live writer's tail is left alone) into the state
  of the service that wrote it.
- `replay`: publishes logged events on a bus at their recorded pace, N times faster, or as fast as
  the bus takes them, under a prefix of their own (default `fleet/replay`, inside the site's ACL),
  since a live stream has exactly one writer.
- `Recorder`: captures every event under `<prefix>/ev/**` into one MCAP file, JSON-encoded with a
  JSON Schema so that Foxglove opens it.
"""

from __future__ import annotations

import importlib
import json
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh
from mcap.writer import CompressionType, Writer

from bus import codec, keys
from bus.domain import Domain, Folded, fold
from bus.envelope import ENVELOPE, Event
from bus.journal import read_events
from bus.service import redact_fields

# service -> "module:ServiceDomain instance" (imported when asked for: a service's domain module is
# light, but the dashboard and the exports need only some of them)
DOMAINS = {
    "gateway": "services.fleet_gateway.domain:DOMAIN",
    "registry": "services.registry.domain:DOMAIN",
    "learner": "services.learner.domain:DOMAIN",
    "labeler": "services.labeler.domain:DOMAIN",
}


def domain_of(service: str) -> Domain[Any]:
    try:
        module, name = DOMAINS[service].split(":")
    except KeyError:
        raise ValueError(f"no service {service!r} to rebuild; one of {sorted(DOMAINS)}") from None
    return getattr(importlib.import_module(module), name)


def rebuild(service: str, journal_dir: Path, until_seq: int | None = None) -> Folded[Any]:
    return fold(domain_of(service), read_events(journal_dir, until_seq=until_seq))


@dataclass
class ReplayStats:
    events: int
    seconds: float


def replay(session: zenoh.Session, events: Iterable[Event], speed: float | None, prefix: str | None = None,
           stop: threading.Event | None = None) -> ReplayStats:
    """Publishes events under `<prefix>/ev/<stream>/<type>`: speed 1 keeps the recorded gaps,
    N is N times faster, None publishes as fast as the bus takes them (reliable, blocking).
    The secret fields of each stream's service are removed first, as its live writer does."""
    redactors = {name: redact_fields(*domain_of(name).secret_fields) for name in DOMAINS}
    prefix = prefix or keys.replay_root()
    start = time.perf_counter()
    first_ns: int | None = None
    n = 0
    for ev in events:
        if stop is not None and stop.is_set():
            break
        if speed is not None:
            first_ns = ev.time_ns if first_ns is None else first_ns
            due = start + (ev.time_ns - first_ns) / 1e9 / speed
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        if ev.stream in redactors:
            ev = redactors[ev.stream](ev)
        session.put(keys.event(ev.stream, ev.type, root=prefix), codec.pack(ev.to_dict()),
                    congestion_control=zenoh.CongestionControl.BLOCK)
        n += 1
    return ReplayStats(n, time.perf_counter() - start)


EVENT_SCHEMA = json.dumps({
    "title": "fleet.Event", "type": "object",
    "properties": {name: {"type": {int: "integer", str: "string", dict: "object"}[f.type]}
                   for name, f in ENVELOPE.items()},
}).encode()


def jsonable(v: Any) -> Any:
    if isinstance(v, bytes):
        return {"bytes_len": len(v)}  # events carry no bulk data; say so rather than fail
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    return v


class Recorder:
    """Writes each event sample it hears into one MCAP file: a channel per stream, JSON messages.

    Samples are queued by the Zenoh callback and written by a thread of its own (never call into
    anything slow from a Zenoh callback); `close` writes the file's summary.
    """

    def __init__(self, session: zenoh.Session, path: Path, prefix: str = "fleet",
                 on_event: Callable[[Event], None] | None = None):
        self.path = Path(path)
        self.file = open(self.path, "wb")  # noqa: SIM115 - the recorder owns the file until close()
        self.writer = Writer(self.file, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="openbot-fleet recorder")
        self.schema = self.writer.register_schema("fleet.Event", "jsonschema", EVENT_SCHEMA)
        self.channels: dict[str, int] = {}
        self.count = 0
        self.on_event = on_event
        self._queue: list[bytes] = []
        self._cv = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._drain, name="recorder", daemon=True)
        self._thread.start()
        self._sub = session.declare_subscriber(keys.events_of("*", root=prefix), self._hear)

    def _hear(self, sample: zenoh.Sample) -> None:
        with self._cv:
            self._queue.append(sample.payload.to_bytes())
            self._cv.notify()

    def _drain(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closing:
                    self._cv.wait()
                batch, self._queue = self._queue, []
                closing = self._closing
            for raw in batch:
                self._write(Event(**codec.unpack(raw, max_bytes=1 << 30)))
            if closing and not batch:
                return

    def _write(self, ev: Event) -> None:
        topic = f"/{ev.stream}"
        if topic not in self.channels:
            self.channels[topic] = self.writer.register_channel(topic, "json", self.schema)
        self.writer.add_message(self.channels[topic], ev.time_ns, json.dumps(jsonable(ev.to_dict())).encode(),
                                time.time_ns(), ev.seq & 0xFFFFFFFF)
        self.count += 1
        if self.on_event:
            self.on_event(ev)

    def close(self) -> int:
        self._sub.undeclare()
        with self._cv:
            self._closing = True
            self._cv.notify()
        self._thread.join()
        self.writer.finish()
        self.file.close()
        return self.count


