"""The control policies a sim process can run: fetched by hash from the registry's public keys, once per
process, kept on disk by hash, and shared by all its robots (each robot has its own PolicyDriver)."""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path
from typing import Any

import zenoh

from fleet import policies
from fleet.errors import FleetError
from robots.app.policy import PolicyRunner

log = logging.getLogger(__name__)


class Models:
    def __init__(self, folder: Path, kind: str = "control"):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.kind = kind
        self.runners: dict[str, PolicyRunner] = {}
        self._heard: dict[str, dict[str, Any]] = {}  # version -> its description, as the registry announced it
        self._refused: set[str] = set()  # versions whose model this process cannot run
        self._lock = threading.Lock()
        self._watch: Any = None

    def watch(self, session: zenoh.Session) -> None:
        """Hear promotions in real time (once per process). The callback runs on a Zenoh thread, so it only
        notes the version; a robot fetches it from its own thread when a request names it."""
        with self._lock:
            if self._watch is None:
                self._watch = policies.watch_live(session, self.kind, self._on_live)

    def _on_live(self, description: dict[str, Any]) -> None:
        if isinstance(description, dict) and "version" in description and "sha" in description:
            log.info("registry: %s is live", description["version"])
            with self._lock:
                self._heard[description["version"]] = description

    def runner(self, session: zenoh.Session, version: str) -> PolicyRunner | None:
        """The model of `version`, fetching it if needed; None when this process cannot get or run it.

        Only versions that are (or were, while this process listened) live can be fetched: the public
        policy keys give the live version's hash, and a model by hash."""
        with self._lock:
            if version in self.runners or version in self._refused:
                return self.runners.get(version)
            desc = self._heard.get(version)
        if desc is None:
            try:
                desc = policies.live(session, self.kind)
            except FleetError as e:
                log.info("no live %s policy to fetch (%s)", self.kind, e)
                return None
            with self._lock:
                self._heard[desc["version"]] = desc
            if desc["version"] != version:
                return None
        path = self.folder / f"{desc['sha']}.onnx"
        try:
            if not path.exists():
                data = policies.fetch_model(session, desc["sha"])
                tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
                tmp.write_bytes(data)
                tmp.replace(path)
            runner = PolicyRunner(path)
        except FleetError as e:
            log.info("fetching %s: %s; trying again later", version, e)
            return None
        except ValueError as e:
            log.warning("policy %s cannot run here: %s", version, e)
            with self._lock:
                self._refused.add(version)
            return None
        with self._lock:
            self.runners.setdefault(version, runner)
            log.info("policy %s loaded (%s)", version, desc["sha"][:12])
            return self.runners[version]

    def close(self) -> None:
        if self._watch is not None:
            self._watch.undeclare()
