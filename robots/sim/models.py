"""The models a sim process can run, of one kind (control policies; or perception backbones, for robots in
backbone mode): fetched by hash from the registry's public keys, once per process, kept on disk by hash, and
shared by all its robots (each robot has its own PolicyDriver).

A promotion heard on the live key is fetched and loaded at once, on this object's own thread (never in the
Zenoh callback), before any request names it; `on_loaded` callbacks then hear (version, sha, wall time):
from that moment every robot of the process has the model loaded."""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from bus import policies
from bus.errors import FleetError
from robots.app.policy import PolicyRunner

log = logging.getLogger(__name__)


class SharedRunners:
    """Loaded models by hash, for the several `Models` of one process (one per worker, --models-per-worker):
    each worker still fetches a model over its own session, as its phone would, but the process loads the
    bytes of one hash into ONNX Runtime once (300 loads of one model on 2 shared cores measure the machine,
    not the fleet)."""

    def __init__(self, keep: int = 3):
        self.keep = keep
        self._runners: dict[str, PolicyRunner] = {}
        self._lock = threading.Lock()

    def get(self, sha: str, load: Callable[[], PolicyRunner]) -> PolicyRunner:
        with self._lock:
            if sha not in self._runners:
                self._runners[sha] = load()
                while len(self._runners) > self.keep:
                    del self._runners[next(iter(self._runners))]
            return self._runners[sha]


class Models:
    def __init__(self, folder: Path, kind: str = "control", prefetch: bool = True, keep: int = 3,
                 shared: SharedRunners | None = None):
        """keep: how many versions stay loaded (the newest); an older one is loaded again from disk if asked.
        shared: load through the process's SharedRunners (this Models still fetches on its own session)."""
        self.folder = Path(folder)
        self.shared = shared
        self.keep = keep
        self.prefetch = prefetch
        self.on_loaded: list[Callable[[str, str, float], None]] = []
        self.loaded_at: dict[str, float] = {}  # sha -> wall time its runner was ready
        self._fetch_lock = threading.Lock()  # one fetch at a time: robots asking together fetch once
        self._todo: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self.folder.mkdir(parents=True, exist_ok=True)
        self.kind = kind
        self.runners: dict[str, PolicyRunner] = {}
        self._heard: dict[str, dict[str, Any]] = {}  # version -> its description, as the registry announced it
        self._live: str | None = None  # the version last announced live (a promotion or a rollback)
        self._refused: set[str] = set()  # versions whose model this process cannot run
        self._lock = threading.Lock()
        self._watch: Any = None

    def watch(self, session: zenoh.Session) -> None:
        """Hear promotions in real time (once per process). The callback runs on a Zenoh thread, so it only
        notes the version; the prefetch thread (or a robot, when a request names a version) fetches it."""
        with self._lock:
            if self._watch is None:
                self._session = session
                self._watch = policies.watch_live(session, self.kind, self._on_live)
                if self.prefetch:
                    self._thread = threading.Thread(target=self._prefetch_loop, name="models", daemon=True)
                    self._thread.start()
                    self._todo.put({})  # the version live now, if any

    def _on_live(self, description: dict[str, Any]) -> None:
        if isinstance(description, dict) and "version" in description and "sha" in description:
            log.info("registry: %s is live", description["version"])
            with self._lock:
                self._heard[description["version"]] = description
                self._live = description["version"]
            if self.prefetch:
                self._todo.put(description)

    def _prefetch_loop(self) -> None:
        while (desc := self._todo.get()) is not None:
            assert self._session is not None
            try:
                version = desc.get("version") or policies.live(self._session, self.kind)["version"]
            except FleetError as e:
                log.info("no live %s policy yet (%s)", self.kind, e)
                continue
            try:
                self.runner(self._session, version)
            except Exception:  # a closed session at shutdown; a broken model is logged in runner()
                log.exception("prefetch of %s", version)

    def live(self, session: zenoh.Session) -> tuple[str, PolicyRunner] | None:
        """The live version and its model, as this process last heard it (asking the registry when it has heard
        nothing yet); None when none is live or it cannot be fetched or run here. A robot asks at each episode's
        start, so it drives the next episode with a version promoted meanwhile (prefetched when announced)."""
        with self._lock:
            version = self._live
        if version is None:
            desc = self._ask_live(session)
            if desc is None:
                return None
            with self._lock:
                self._live = version = self._live or desc["version"]
        runner = self.runner(session, version)
        return None if runner is None else (version, runner)

    def _ask_live(self, session: zenoh.Session) -> dict | None:
        """The registry's live version now (recorded as heard); None when none is live or none answers."""
        try:
            desc = policies.live(session, self.kind)
        except FleetError as e:
            log.info("no live %s version (%s)", self.kind, e)
            return None
        with self._lock:
            self._heard.setdefault(desc["version"], desc)
        return desc

    def runner(self, session: zenoh.Session, version: str) -> PolicyRunner | None:
        """The model of `version`, fetching it if needed; None when this process cannot get or run it.

        Only versions that are (or were, while this process listened) live can be fetched: the public
        policy keys give the live version's hash, and a model by hash."""
        with self._lock:
            if version in self.runners or version in self._refused:
                return self.runners.get(version)
            desc = self._heard.get(version)
        if desc is None:
            desc = self._ask_live(session)
            if desc is None or desc["version"] != version:
                return None
        with self._fetch_lock:
            with self._lock:
                if version in self.runners or version in self._refused:
                    return self.runners.get(version)
            path = self.folder / f"{desc['sha']}.onnx"
            try:
                if not path.exists():
                    data = policies.fetch_model(session, desc["sha"])
                    tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
                    tmp.write_bytes(data)
                    tmp.replace(path)
                runner = (self.shared.get(desc["sha"], lambda: PolicyRunner(path)) if self.shared is not None
                          else PolicyRunner(path))
            except FleetError as e:
                log.info("fetching %s: %s; trying again later", version, e)
                return None
            except ValueError as e:
                log.warning("policy %s cannot run here: %s", version, e)
                with self._lock:
                    self._refused.add(version)
                return None
            t = time.time()
            with self._lock:
                self.runners.setdefault(version, runner)
                while len(self.runners) > self.keep:  # robots driving an old one hold their own reference
                    del self.runners[next(iter(self.runners))]
                self.loaded_at.setdefault(desc["sha"], t)
                log.info("policy %s loaded (%s)", version, desc["sha"][:12])
                listeners = list(self.on_loaded)
            for f in listeners:
                f(version, desc["sha"], t)
            return runner

    def close(self) -> None:
        if self._watch is not None:
            self._watch.undeclare()
        if self._thread is not None:
            self._todo.put(None)
            self._thread.join(timeout=35)
