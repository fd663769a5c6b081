"""The robot on the bus, as its worker's authenticated user: presence, requests, claims, uploads.

A recording is first written to a durable local outbox (atomic and fsynced) and deleted only after
the gateway acknowledged it, so a robot that loses the network, or is switched off, uploads it when
it is back; the gateway keys uploads by content hash, so a retry after a lost answer is harmless.
All bus calls run on this object's threads or the caller's, never in a Zenoh callback.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from fleet import client, codec, keys
from fleet.blobs import sha256
from fleet.errors import FleetError
from fleet.session import BusConfig, open_session

log = logging.getLogger(__name__)

RETRYABLE = frozenset({"unavailable", "internal"})


def _write_durable(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@dataclass(frozen=True)
class OutboxItem:
    sha: str
    claim_id: str
    path: Path


class Outbox:
    """`<sha>.mcap` and its `<sha>.json` ({claim_id}); the json is written last, so a crash between
    the two leaves no item (the recording would be lost, not half-sent). Failed items (the gateway
    refused them for good) move to `failed/` with the error beside them."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        (self.folder / "failed").mkdir(parents=True, exist_ok=True)
        for tmp in self.folder.glob("*.tmp"):
            tmp.unlink()

    def put(self, claim_id: str, recording: bytes) -> str:
        sha = sha256(recording)
        _write_durable(self.folder / f"{sha}.mcap", recording)
        _write_durable(self.folder / f"{sha}.json", json.dumps({"claim_id": claim_id}).encode())
        return sha

    def pending(self) -> list[OutboxItem]:
        items = []
        for meta in sorted(self.folder.glob("*.json"), key=lambda p: p.stat().st_mtime):
            rec = meta.with_suffix(".mcap")
            try:
                claim_id = json.loads(meta.read_text())["claim_id"]
            except (OSError, ValueError, KeyError):
                continue
            if rec.exists():
                items.append(OutboxItem(meta.stem, claim_id, rec))
        return items

    def done(self, sha: str) -> None:
        (self.folder / f"{sha}.json").unlink(missing_ok=True)
        (self.folder / f"{sha}.mcap").unlink(missing_ok=True)

    def fail(self, sha: str, error: str) -> None:
        for ext in (".mcap", ".json"):
            src = self.folder / f"{sha}{ext}"
            if src.exists():
                src.replace(self.folder / "failed" / src.name)
        (self.folder / "failed" / f"{sha}.error").write_text(error + "\n")


class FleetLink:
    def __init__(self, cfg: BusConfig, user: str, robot: str, outbox: Path, renew_s: float = 10.0,
                 retry_s: float = 2.0):
        self.cfg, self.user, self.robot = cfg, keys.check_name(user, "user"), keys.check_name(robot, "robot")
        self.outbox = Outbox(outbox)
        self.renew_s = renew_s
        self.retry_s = retry_s
        self.session: zenoh.Session | None = None
        self.notifications: queue.Queue[dict[str, Any]] = queue.Queue()
        self.results: dict[str, dict[str, Any]] = {}  # sha -> the gateway's answer (or {"error": ...})
        self._held: set[str] = set()  # claims kept alive: driving, or waiting in the outbox
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._threads: list[threading.Thread] = []
        self._token: Any = None
        self._sub: Any = None

    # ---- lifecycle ----
    def start(self) -> FleetLink:
        """Returns at once; the session opens in the background (`open_session` waits for the router,
        retrying until it answers or the link closes); from then on it reconnects on its own."""
        for target in (self._connect_loop, self._upload_loop, self._renew_loop):
            t = threading.Thread(target=target, name=target.__name__, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def wait_ready(self, timeout: float) -> bool:
        return self._ready.wait(timeout)

    def _connect_loop(self) -> None:
        try:
            session = open_session(self.cfg, persistent=True, stop=self._stop)
        except FleetError:
            return  # closed before the router ever answered
        self._token = session.liveliness().declare_token(keys.live("robot", f"{self.user}/{self.robot}"))
        self._sub = session.declare_subscriber(keys.user_notify(self.user, "request"), self._on_notify)
        self.session = session
        self._ready.set()
        self._wake.set()

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        for t in self._threads:
            t.join(timeout=65)  # an upload in flight finishes or times out (60 s)
        for thing in (self._sub, self._token):
            with contextlib.suppress(Exception):
                thing.undeclare()
        if self.session is not None:
            self.session.close()

    def _on_notify(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(FleetError):
            self.notifications.put(codec.unpack(sample.payload.to_bytes()))

    # ---- the worker's commands ----
    def _call(self, command: str, body: dict[str, Any] | None = None, timeout: float = 5.0) -> Any:
        if self.session is None:
            raise FleetError("unavailable", "the bus is not reachable yet; the robot keeps trying")
        return client.as_user(self.session, self.user, command, body, timeout=timeout)

    def requests(self) -> list[dict[str, Any]]:
        return self._call("requests")

    def network_ok(self) -> bool:
        try:
            self._call("stats", timeout=2.0)
            return True
        except FleetError:
            return False

    def claim(self, request_id: str) -> dict[str, Any]:
        answer = self._call("claim", {"request_id": request_id, "robot": self.robot})
        self.hold(answer["claim_id"])
        return answer

    def hold(self, claim_id: str) -> None:
        """Renew this claim's lease until its recording is acknowledged or it is released."""
        with self._lock:
            self._held.add(claim_id)

    def release(self, claim_id: str) -> None:
        with self._lock:
            self._held.discard(claim_id)
        try:
            self._call("release", {"claim_id": claim_id})
        except FleetError as e:
            log.info("release of %s: %s (the lease runs out on its own)", claim_id, e)

    def submit(self, claim_id: str, recording: bytes) -> str:
        """Durably queues a recording for upload; returns its sha (see `results`)."""
        sha = self.outbox.put(claim_id, recording)
        self.hold(claim_id)
        self._wake.set()
        return sha

    # ---- background work ----
    def _upload_loop(self) -> None:
        while not self._stop.is_set():
            if not self._ready.wait(0.5):
                continue
            for item in self.outbox.pending():
                if self._stop.is_set():
                    return
                self._upload(item)
            self._wake.wait(self.retry_s)
            self._wake.clear()

    def _upload(self, item: OutboxItem) -> None:
        assert self.session is not None  # set before _ready
        try:
            answer = client.upload(self.session, self.user, item.claim_id, item.path.read_bytes(), timeout=60.0)
        except FleetError as e:
            if e.code in RETRYABLE:
                log.info("upload of %s not answered (%s); it stays in the outbox", item.sha[:12], e.code)
                return
            log.warning("the gateway refused upload %s: %s; moved to %s/failed", item.sha[:12], e, self.outbox.folder)
            self.outbox.fail(item.sha, str(e))
            self.results[item.sha] = {"error": e.to_dict()}
        else:
            self.outbox.done(item.sha)
            self.results[item.sha] = answer
        with self._lock:
            self._held.discard(item.claim_id)

    def _renew_loop(self) -> None:
        while not self._stop.wait(self.renew_s):
            with self._lock:
                held = sorted(self._held)
            for claim_id in held:
                try:
                    self._call("renew", {"claim_id": claim_id})
                except FleetError as e:
                    if e.code == "no_claim":
                        with self._lock:
                            self._held.discard(claim_id)
                    log.info("renew of %s: %s", claim_id, e)
