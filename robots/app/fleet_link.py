"""The robot on the bus, as its worker's authenticated user: presence, requests, claims, uploads.

`UserBus` is one worker's session (the router's ACL authenticates a session as one user), with one
notification subscriber, one thread that renews every held claim and one that uploads every robot's
outbox; `RobotLink` is what one robot sees of it. A real robot has a session of its own: `FleetLink`,
a robot with a `UserBus` of one. A process hosting hundreds of sim robots shares one `UserBus` per
worker among them (robots/sim), since a session per robot costs a transport, threads and some MB.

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
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from bus import client, keys
from bus.blobs import sha256
from bus.errors import FleetError
from bus.schema import CommandBody
from bus.session import BusConfig, close_session, open_session
from bus.watchdog import Watchdog
from contracts.gateway import ClaimRequest, MyStats, ReleaseClaim

log = logging.getLogger(__name__)

RETRYABLE = frozenset({"unavailable", "internal"})
#: An answer to `requests` younger than this, with no notification since, serves every robot of the worker.
REQUESTS_TTL_S = 1.0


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


class RobotLink:
    def __init__(self, bus: UserBus, robot: str, outbox: Path):
        self.bus, self.user, self.robot = bus, bus.user, keys.check_name(robot, "robot")
        self.outbox = Outbox(outbox)
        self._seen = 0  # the worker's notification count when this robot last looked at the requests
        self.results: dict[str, dict[str, Any]] = {}  # sha -> the gateway's answer (or {"error": ...})
        self._token: Any = None

    @property
    def session(self) -> zenoh.Session | None:
        return self.bus.session

    def wait_ready(self, timeout: float) -> bool:
        return self.bus.wait_ready(timeout)

    def _call(self, body: CommandBody, timeout: float = 5.0) -> Any:
        return self.bus.call(body.NAME, body.to_body(), timeout)

    def requests(self) -> list[dict[str, Any]]:
        self._seen = self.bus.news
        return self.bus.requests()

    def wait_news(self, timeout: float) -> bool:
        """Until a request notification arrives that this robot has not seen when it last looked at the
        requests (True), or `timeout` passes (False). The worker's notifications as a count, not a queue per
        robot: with many robots per worker a queue each costs a put per robot per fleet event."""
        return self.bus.wait_news(self._seen, timeout)

    def network_ok(self) -> bool:
        try:
            self._call(MyStats(), timeout=2.0)
            return True
        except FleetError:
            return False

    def claim(self, request_id: str) -> dict[str, Any]:
        answer = self._call(ClaimRequest(request_id=request_id, robot=self.robot))
        self.bus.hold(answer["claim_id"])
        return answer

    def release(self, claim_id: str) -> None:
        self.bus.unhold(claim_id)
        try:
            self._call(ReleaseClaim(claim_id=claim_id))
        except FleetError as e:
            log.info("release of %s: %s (the lease runs out on its own)", claim_id, e)

    def submit(self, claim_id: str, recording: bytes) -> str:
        """Durably queues a recording for upload; returns its sha (see `results`)."""
        sha = self.outbox.put(claim_id, recording)
        self.bus.hold(claim_id)
        self.bus.wake()
        return sha

    def leave(self) -> None:
        """Undeclares the presence token; the session is the UserBus's to close."""
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()
            self._token = None


class UserBus:
    def __init__(self, cfg: BusConfig, user: str, renew_s: float = 10.0, retry_s: float = 2.0):
        self.cfg, self.user = cfg, keys.check_name(user, "user")
        self.renew_s, self.retry_s = renew_s, retry_s
        self.session: zenoh.Session | None = None
        self.robots: list[RobotLink] = []
        self._held: set[str] = set()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._threads: list[threading.Thread] = []
        self._sub: Any = None
        self._watchdog: Watchdog | None = None
        self.replaced = 0  # sessions replaced for deafness
        self.upload_cpu_s = 0.0  # CPU of this worker's upload thread (reading the outbox, sending)
        # The worker's open requests, asked once for all of their robots here: an answer younger than
        # REQUESTS_TTL_S, with no notification since, is given again (a stale one costs a refused claim).
        self._requests: tuple[float, int, list[dict[str, Any]]] | None = None
        self.news = 0  # request notifications heard so far
        self._news_cv = threading.Condition()
        self._requests_lock = threading.Lock()
        self.requests_asked = 0

    def add(self, robot: str, outbox: Path) -> RobotLink:
        link = RobotLink(self, robot, outbox)
        self.robots.append(link)
        return link

    def start(self) -> UserBus:
        for target in (self._connect, self._upload_loop, self._renew_loop):
            t = threading.Thread(target=target, name=f"{self.user}-{target.__name__.strip('_')}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def wait_ready(self, timeout: float) -> bool:
        return self._ready.wait(timeout)

    def _connect(self) -> None:
        """Opens the session (waiting for the router), declares the robots' presence and the worker's
        notifications, and watches the session: one gone deaf (bus.watchdog: a Zenoh link task that
        panicked) is replaced by a new one, here, the robots driving on."""
        try:
            session = open_session(self.cfg, persistent=True, stop=self._stop)
        except FleetError:
            return  # closed before the router ever answered
        old, old_sub = self.session, self._sub
        for r in self.robots:
            if old is None or r._token is not None:  # not those that left meanwhile
                r._token = session.liveliness().declare_token(keys.live("robot", f"{self.user}/{r.robot}"))
        self._sub = session.declare_subscriber(keys.user_notify(self.user, "request"), self._on_notify)
        self.session = session
        self._watchdog = Watchdog(session, keys.user(self.user, "probe"), self._replace).start()
        if old is not None:
            with contextlib.suppress(Exception):
                old_sub.undeclare()
            close_session(old)  # and the old tokens with it
        self._ready.set()
        self._wake.set()

    def _replace(self, why: str) -> None:
        if self._stop.is_set():
            return
        self.replaced += 1
        log.warning("%s: %s; opening a new session", self.user, why)
        self._connect()

    def requests(self) -> list[dict[str, Any]]:
        with self._requests_lock:
            cached, news = self._requests, self.news
            if cached is not None and cached[1] == news and time.monotonic() - cached[0] < REQUESTS_TTL_S:
                return list(cached[2])
            t = time.monotonic()
            answer = self.call("requests")
            self.requests_asked += 1
            self._requests = (t, news, answer)  # stale at once if a notification arrived meanwhile
            return list(answer)

    def _on_notify(self, sample: zenoh.Sample) -> None:
        """A request of this worker changed (its body does not matter: the robots ask for the requests)."""
        with self._news_cv:
            self.news += 1  # and the cached requests are stale
            self._news_cv.notify_all()

    def wait_news(self, seen: int, timeout: float) -> bool:
        with self._news_cv:
            return self._news_cv.wait_for(lambda: self.news != seen, timeout)

    def call(self, command: str, body: dict[str, Any] | None = None, timeout: float = 5.0) -> Any:
        if self.session is None:
            raise FleetError("unavailable", "the bus is not reachable yet; the robot keeps trying")
        return client.as_user(self.session, self.user, command, body, timeout=timeout)

    def hold(self, claim_id: str) -> None:
        with self._lock:
            self._held.add(claim_id)

    def unhold(self, claim_id: str) -> None:
        with self._lock:
            self._held.discard(claim_id)

    def wake(self) -> None:
        self._wake.set()

    def pending(self) -> int:
        return sum(len(r.outbox.pending()) for r in self.robots)

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._watchdog is not None:
            self._watchdog.close()
        for t in self._threads:
            t.join(timeout=65)  # an upload in flight finishes or times out (60 s)
        for r in self.robots:
            r.leave()
        if self._sub is not None:
            with contextlib.suppress(Exception):
                self._sub.undeclare()
        if self.session is not None:
            close_session(self.session)

    # ---- background work, for all of this worker's robots here ----
    def _upload_loop(self) -> None:
        while not self._stop.is_set():
            if not self._ready.wait(0.5):
                continue
            self._wake.clear()
            for r in self.robots:
                for item in r.outbox.pending():
                    if self._stop.is_set():
                        return
                    self._upload(r, item)
            self._wake.wait(self.retry_s)

    def _upload(self, r: RobotLink, item: OutboxItem) -> None:
        assert self.session is not None  # set before _ready
        t = time.thread_time()
        try:
            self._send(r, item)
        finally:
            self.upload_cpu_s += time.thread_time() - t

    def _send(self, r: RobotLink, item: OutboxItem) -> None:
        assert self.session is not None
        try:
            answer = client.upload(self.session, self.user, item.claim_id, item.path.read_bytes(), timeout=60.0)
        except FleetError as e:
            if e.code in RETRYABLE:
                log.info("upload of %s not answered (%s); it stays in the outbox", item.sha[:12], e.code)
                return
            log.warning("the gateway refused upload %s: %s; moved to %s/failed", item.sha[:12], e, r.outbox.folder)
            r.outbox.fail(item.sha, str(e))
            r.results[item.sha] = {"error": e.to_dict()}
        else:
            r.outbox.done(item.sha)
            r.results[item.sha] = answer
        self.unhold(item.claim_id)

    def _renew_loop(self) -> None:
        while not self._stop.wait(self.renew_s):
            with self._lock:
                held = sorted(self._held)
            for claim_id in held:
                if self._stop.is_set():
                    return
                try:
                    self.call("renew", {"claim_id": claim_id})
                except FleetError as e:
                    if e.code == "no_claim":
                        self.unhold(claim_id)
                    log.info("renew of %s: %s", claim_id, e)


class FleetLink(RobotLink):
    """A robot with a session of its own (a real robot): a `UserBus` of one."""

    def __init__(self, cfg: BusConfig, user: str, robot: str, outbox: Path, renew_s: float = 10.0,
                 retry_s: float = 2.0):
        bus = UserBus(cfg, user, renew_s, retry_s)
        super().__init__(bus, robot, outbox)
        bus.robots.append(self)

    def start(self) -> FleetLink:
        """Returns at once; the session opens in the background (`open_session` waits for the router,
        retrying until it answers or the link closes); from then on it reconnects on its own."""
        self.bus.start()
        return self

    def close(self) -> None:
        self.bus.close()
