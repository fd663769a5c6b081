"""The imperative shell of a service: Zenoh, the journal and the clock around a pure Domain.

One worker thread owns the state. Zenoh callbacks only enqueue (never call Zenoh from inside a
Zenoh callback); the worker takes queries in batches, decides each against the state, appends all
of the batch's events to the journal with one fsync (group commit), and only then publishes the
events and answers the commands.
"""

from __future__ import annotations

import itertools
import logging
import queue
import re
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import zenoh

from bus import codec, keys
from bus.blobs import SHA_RE, BlobStore
from bus.domain import Answer, Command, CommandSpec, Domain, Draft, Folded, Notice, Tick, causation, fold
from bus.envelope import Event
from bus.errors import FleetError, invalid
from bus.journal import Journal
from bus.schema import CommandBody, Field, validate

log = logging.getLogger(__name__)

COMMAND_ID_RE = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")
COMMAND_ENVELOPE = {
    "command_id": Field(str, check=lambda v: None if COMMAND_ID_RE.match(v) else
                        "must be 1-64 of A-Z a-z 0-9 _ . : - (a uuid is good)"),
    "body": Field(dict),
}
BATCH = 256
JOURNAL_PAGE = 5000


class _LocalQuery:
    """A command the service gives itself (from its own threads): it goes through the same parsing,
    idempotency, decide and journal as a query from the bus; its answer resolves a Future."""

    def __init__(self, key: str, payload: bytes):
        self.key_expr = key
        self.payload = zenoh.ZBytes(payload)
        self.attachment = None
        self.parameters: dict[str, str] = {}
        self.answer: Future[Any] = Future()

    def reply(self, key: str, payload: bytes) -> None:
        self.answer.set_result(codec.unpack(payload, max_bytes=1 << 31))

    def reply_err(self, payload: bytes) -> None:
        self.answer.set_exception(FleetError.from_dict(codec.unpack(payload)))

    def drop(self) -> None:
        if not self.answer.done():
            self.answer.set_exception(FleetError("internal", f"{self.key_expr} got no answer"))


@dataclass
class _Pending:
    query: zenoh.Query
    command: Command[Any]
    prepared: Future[Command[Any]] | None  # the command after its prepare step, once that I/O is done


@dataclass
class Inbound:
    kind: str  # "service" | "user" | "journal" | extra queryable names
    query: zenoh.Query


def reply_ok(q: zenoh.Query, result: Any) -> None:
    q.reply(q.key_expr, codec.pack(result))


def reply_error(q: zenoh.Query, err: FleetError) -> None:
    q.reply_err(codec.pack(err.to_dict()))


class ServiceShell:
    def __init__(self, name: str, domain: Domain[Any], session: zenoh.Session, journal: Journal,
                 tick_s: float | None = None,
                 notices: Callable[[Any, Event], list[Notice]] | None = None,
                 on_events: Callable[[Any, list[Event]], None] | None = None):
        self.name = name
        self.domain = domain
        self.session = session
        self.journal = journal
        self.tick_s = tick_s
        self.notices = notices or (lambda state, ev: [])
        self.redact = redact_fields(*domain.secret_fields)
        self.on_events = on_events or (lambda state, evs: None)
        self.inbox: queue.Queue[Inbound] = queue.Queue()
        self.stop = threading.Event()
        self.extra: dict[str, Callable[[zenoh.Query, Any], None]] = {}
        started = time.perf_counter()
        self.folded: Folded[Any] = fold(domain, journal.read())
        log.info("%s: replayed %d events in %.2f s%s", name, self.folded.seq, time.perf_counter() - started,
                 f" (repaired {journal.repaired})" if journal.repaired else "")
        self._declared: list[Any] = []
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix=f"{name}-prepare")

    @property
    def state(self) -> Any:
        return self.folded.state

    def serve(self, key: str, kind: str, handler: Callable[[zenoh.Query, Any], None]) -> None:
        """An extra queryable answered by the worker thread: handler(query, state)."""
        self.extra[kind] = handler
        self._declare(key, kind)

    def submit(self, body: CommandBody, command_id: str | None = None) -> Future[Any]:
        """Queues one of this service's own commands, as if it came over the bus (its wire body,
        validated again like any other); the Future resolves to its answer once its events are
        durable (or raises its FleetError)."""
        q = _LocalQuery(keys.command(self.name, body.NAME),
                        codec.pack({"command_id": command_id or new_command_id(), "body": body.to_body()}))
        self.inbox.put(Inbound("service", q))  # type: ignore[arg-type]
        return q.answer

    def serve_blobs(self, store: BlobStore) -> None:
        """Answers `<prefix>/blob/<sha>` for the blobs this service owns; silent on others, which
        another owner may have."""
        def blob(q: zenoh.Query, state: Any) -> None:
            sha = str(q.key_expr).rsplit("/", 1)[-1]
            if SHA_RE.match(sha) and store.has(sha):
                q.reply(q.key_expr, store.get(sha))

        self.serve(keys.blob("*"), "blob", blob)

    def _declare(self, key: str, kind: str) -> None:
        self._declared.append(self.session.declare_queryable(key, lambda q: self.inbox.put(Inbound(kind, q))))

    def start(self) -> None:
        stream = self.domain.stream
        if self.domain.service_commands:
            self._declare(keys.commands_of(self.name), "service")
        if self.domain.user_commands:
            self._declare(keys.user_commands(), "user")
        self._declare(keys.journal(stream), "journal")
        self._declared.append(self.session.liveliness().declare_token(keys.live("service", self.name)))

    def run(self) -> None:
        """The worker loop; returns when `stop` is set."""
        next_tick = time.monotonic()
        while not self.stop.is_set():
            batch: list[Inbound] = []
            try:
                batch.append(self.inbox.get(timeout=0.1))
                while len(batch) < BATCH:
                    batch.append(self.inbox.get_nowait())
            except queue.Empty:
                pass
            tick = self.tick_s is not None and time.monotonic() >= next_tick
            if tick:
                next_tick = time.monotonic() + (self.tick_s or 0)
            if batch or tick:
                self.process(batch, tick)

    def process(self, batch: list[Inbound], tick: bool = False) -> None:
        now = time.time_ns()
        events: list[Event] = []
        # First the I/O of the prepare steps, in parallel (uploads: hashing and durable blob writes,
        # which read no state); then, in arrival order, each command is decided against the state.
        started = [self._guarded(item, lambda item=item: self._start(item, now)) for item in batch]
        replies = [s if callable(s) else self._guarded(item, lambda s=s: self._finish(s, events))
                   for item, s in zip(batch, started, strict=True)]
        if tick:
            cmd = Command(Tick.NAME, f"tick-{now}", Tick(), None, now)
            decision = self.domain.decide(self.state, cmd)
            if not isinstance(decision, Answer):
                self._stage(cmd, decision, events)
        self.journal.append(events)
        for ev in events:
            self.session.put(keys.event(ev.stream, ev.type), codec.pack(self.redact(ev).to_dict()),
                             congestion_control=zenoh.CongestionControl.BLOCK)
            for n in self.notices(self.state, ev):
                self.session.put(n.key, codec.pack(n.body), congestion_control=zenoh.CongestionControl.BLOCK)
        for r in replies:
            r()
        for item in batch:
            item.query.drop()
        # Side effects of the events come after the replies: the gateway's users file makes the router
        # reload, and a reply still on its way through the router would be lost. (A crash before this
        # line loses nothing: the gateway writes its users file from the folded state at start.)
        if events:
            self.on_events(self.state, events)

    def _guarded(self, item: Inbound, step: Callable[[], Any]) -> Any:
        """Runs one step of a query; a refusal or a bug becomes its error reply, never a hang."""
        try:
            return step()
        except FleetError as e:
            log.info("%s: %s refused: %s", self.name, item.query.key_expr, e)
            return lambda q=item.query, e=e: reply_error(q, e)
        except Exception as e:
            log.exception("%s: %s failed", self.name, item.query.key_expr)
            err = FleetError("internal", f"{type(e).__name__}: {e}; see the {self.name} log")
            return lambda q=item.query, e=err: reply_error(q, e)

    def _start(self, item: Inbound, now: int) -> Callable[[], None] | _Pending:
        q = item.query
        if item.kind in ("service", "user"):
            cmd, spec = self._parse(item, now)
            done = self.folded.answers.get(causation(cmd))
            if done is not None:
                return lambda: reply_ok(q, done)
            return _Pending(q, cmd, self._pool.submit(spec.prepare, cmd) if spec.prepare else None)
        if item.kind == "journal":
            raw = q.parameters.get("after") or "0"
            if not raw.isdigit():
                raise invalid(f"journal parameter after={raw!r} must be a seq (a non-negative integer)")
            after = int(raw)
            page = [self.redact(ev).to_dict() for ev in itertools.islice(self.journal.read(after), JOURNAL_PAGE)]
            return lambda: reply_ok(q, {"events": page, "last_seq": self.journal.last_seq})
        self.extra[item.kind](q, self.state)
        return lambda: None

    def _finish(self, p: _Pending, events: list[Event]) -> Callable[[], None]:
        done = self.folded.answers.get(causation(p.command))  # the same command twice in one batch
        if done is not None:
            return lambda: reply_ok(p.query, done)
        cmd = p.prepared.result() if p.prepared else p.command
        decision = self.domain.decide(self.state, cmd)
        result = decision.result if isinstance(decision, Answer) else self._stage(cmd, decision, events)
        return lambda: reply_ok(p.query, result)

    def _parse(self, item: Inbound, now: int) -> tuple[Command[Any], CommandSpec]:
        key = str(item.query.key_expr)
        name = key.rsplit("/", 1)[-1]
        user = keys.user_of(key) if item.kind == "user" else None
        specs = self.domain.user_commands if item.kind == "user" else self.domain.service_commands
        spec = specs.get(name)
        if spec is None:
            raise FleetError("unknown_command", f"{self.name} has no command {name!r}; it has {sorted(specs)}")
        payload = item.query.payload
        if spec.bulk_field:
            attachment = item.query.attachment
            if attachment is None or payload is None:
                raise invalid(f"command {name} sends its {spec.bulk_field} as the payload and msgpack "
                              "{command_id, body} as the attachment (bus.client.call(..., bulk=data))")
            if len(payload) > spec.max_bytes:
                raise FleetError("too_large", f"{spec.bulk_field} of {len(payload)} bytes is over the limit of "
                                 f"{spec.max_bytes}; record a shorter episode or raise the limit")
            envelope_bytes, bulk = attachment.to_bytes(), payload.to_bytes()
        elif payload is None:
            raise invalid(f"command {name} has no payload; send msgpack {{command_id, body}}")
        else:
            envelope_bytes, bulk = payload.to_bytes(), None
        env = validate(COMMAND_ENVELOPE, codec.unpack(envelope_bytes, spec.max_bytes if bulk is None else 1 << 16),
                       "command")
        body = env["body"]
        if spec.bulk_field:
            if spec.bulk_field in body:
                raise invalid(f"{spec.bulk_field} goes in the payload, not in the body",
                              {spec.bulk_field: "not allowed in the body"})
            body = {**body, spec.bulk_field: bulk}
        return Command(name, env["command_id"], spec.body.parse(body, f"{name} body"), user, now), spec

    def _stage(self, cmd: Command[Any], drafts: list[Draft], events: list[Event]) -> Any:
        """Applies the drafts as events (durable once the batch is appended); returns the answer."""
        if not drafts:
            return None
        cause = causation(cmd)
        for d in drafts:
            ev = Event(self.domain.stream, self.folded.seq + 1, d.type, cmd.now_ns, self.name, cause, d.body)
            fold(self.domain, [ev], self.folded)
            events.append(ev)
        return self.folded.answers[cause]

    def close(self) -> None:
        self.stop.set()
        for d in self._declared:
            d.undeclare()
        self._pool.shutdown()
        self.journal.close()


def new_command_id() -> str:
    return uuid.uuid4().hex


def redact_fields(*names: str) -> Callable[[Event], Event]:
    """Drops secret fields from events before they leave the process (the journal keeps them)."""
    def redact(ev: Event) -> Event:
        if not any(n in ev.body for n in names):
            return ev
        return replace(ev, body={k: v for k, v in ev.body.items() if k not in names})
    return redact
