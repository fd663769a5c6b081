"""One simulated robot on the bus, as its worker's authenticated user: learn of requests, claim one, drive
the episode (teleop by the sim worker, or the policy under the dead-man), review it by rule, submit it to
the durable outbox, repeat. Claims, renewals and uploads run in real time on its worker's UserBus threads and this
robot's own thread; the stepping of the sim runs on the process's Stepper.

With `backbones` (the process's perception Models: backbone mode), a policy episode is driven with the
perception version live when it starts (the one the registry last announced, prefetched when it was): the
policy reads the backbone's boundary on the camera image, and a robot takes no policy claim while no perception
version is live.

`slots` (a semaphore shared by the process's robots) bounds how many drive at once: a robot takes a slot
before it looks for a claim and gives it back after its recording is in the outbox, so a process of many
robots finishes episodes at the rate its CPU steps them instead of stepping all of them slowly."""

from __future__ import annotations

import logging
import random
import threading
import time
from collections import Counter
from typing import Any

from bus.errors import FleetError
from robots.app.fleet_link import RobotLink
from robots.app.policy import PolicyRunner
from robots.sim.drive import SimDrive
from robots.sim.models import Models
from robots.sim.stepper import Slots, Stepper, StepperStopped

log = logging.getLogger(__name__)

Backbone = tuple[str, PolicyRunner]  # a perception version and its model
Found = tuple[dict[str, Any], dict[str, Any], PolicyRunner | None, Backbone | None]  # request, claim, models

POLL_S = 3.0  # look at the requests this often even without a notification (one may have been missed)


class SimRobot:
    def __init__(self, drive: SimDrive, link: RobotLink, models: Models, stepper: Stepper,
                 max_episodes: int | None = None, slots: Slots | None = None, backbones: Models | None = None):
        self.drive, self.link, self.models, self.stepper = drive, link, models, stepper
        self.backbones = backbones
        self.max_episodes = max_episodes
        self.slots = slots
        self.name = drive.robot
        self.submitted: list[str] = []  # shas put into the outbox
        self.models_loaded: dict[str, float] = {}  # model sha -> wall time this robot had it loaded
        self.finishing: threading.Event | None = None  # set: take no new claim, finish what is started
        self.failed_checks = 0
        self._said_no_backbone = False
        self.cpu_s: Counter[str] = Counter()  # this robot's thread CPU by phase (the stepping is the Stepper's)
        self._rng = random.Random(f"{drive.seed}/{drive.index}")
        self._thread: threading.Thread | None = None

    def start(self, stop: threading.Event) -> SimRobot:
        for m in (self.models, self.backbones):
            if m is not None:
                m.on_loaded.append(self._on_model)
        self._thread = threading.Thread(target=self._run, args=(stop,), name=self.name, daemon=True)
        self._thread.start()
        return self

    def _on_model(self, version: str, sha: str, t: float) -> None:
        """The process loaded a model: this robot has it (the runner is shared) from now on."""
        self.models_loaded.setdefault(sha, t)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def done(self) -> bool:
        return self.max_episodes is not None and len(self.submitted) >= self.max_episodes

    def _run(self, stop: threading.Event) -> None:
        try:
            def quitting() -> bool:
                return stop.is_set() or self.done or bool(self.finishing and self.finishing.is_set())

            while not quitting():
                if not self.link.wait_ready(1.0):
                    continue
                assert self.link.session is not None
                self.models.watch(self.link.session)
                if self.backbones is not None:
                    self.backbones.watch(self.link.session)
                if self.slots is not None and not self.slots.acquire(quitting):
                    continue
                try:
                    found = None if quitting() else self._next_claim()
                    if found is not None:
                        self._episode(stop, *found)
                finally:
                    if self.slots is not None:
                        self.slots.release()
                if found is None and not quitting():
                    self._wait_for_news()  # without the slot: another robot may drive meanwhile
        except StepperStopped:
            pass  # the process stops
        except Exception:
            log.exception("%s stopped on an error", self.name)

    # ---- requests and claims ----
    def _next_claim(self) -> Found | None:
        try:
            t = time.thread_time()
            requests = self.link.requests()
            self.cpu_s["requests"] += time.thread_time() - t
        except FleetError as e:
            log.debug("%s: requests: %s", self.name, e)
            return None
        self._rng.shuffle(requests)  # robots of one user spread over the requests rather than all race for one
        for req in requests:
            runner, backbone = None, None
            if req["policy"] != "teleop":
                runner = self.models.runner(self.link.session, req["policy"])  # type: ignore[arg-type]
                if runner is None:
                    continue
                if self.backbones is not None:
                    backbone = self.backbones.live(self.link.session)  # type: ignore[arg-type]
                    if backbone is None:
                        say = log.debug if self._said_no_backbone else log.info
                        say("%s: no live perception version to drive %s with (backbone mode); publish and promote "
                            "one (fleet policy publish --kind perception)", self.name, req["policy"])
                        self._said_no_backbone = True
                        continue
            try:
                t = time.thread_time()
                claim = self.link.claim(req["request_id"])
                self.cpu_s["claim"] += time.thread_time() - t
            except FleetError as e:
                log.debug("%s: claim %s: %s", self.name, req["request_id"], e)
                continue
            return req, claim, runner, backbone
        return None

    def _wait_for_news(self) -> None:
        """Until a request notification arrives (or about POLL_S passes)."""
        self.link.wait_news(POLL_S * (0.8 + 0.4 * self._rng.random()))

    # ---- one episode ----
    def _episode(self, stop: threading.Event, req: dict[str, Any], claim: dict[str, Any],
                 runner: PolicyRunner | None, backbone: Backbone | None) -> None:
        d, claim_id = self.drive, claim["claim_id"]
        t = time.thread_time()
        network = self.link.network_ok()  # the bus call here; the world is built on the stepping thread
        try:
            failed = self.stepper.call(lambda: d.begin(req["request_id"], claim_id, req["policy"], req["task"],
                                                       lambda: network, runner, backbone))
        except StepperStopped:
            self.link.release(claim_id)
            raise
        self.cpu_s["begin"] += time.thread_time() - t
        if failed:
            self.failed_checks += 1
            log.warning("%s: checks failed (%s); the claim goes back", self.name, ", ".join(failed))
            self.link.release(claim_id)
            stop.wait(1.0)
            return
        if not self.stepper.drive(d):
            d.abandon()
            log.info("%s: stopped mid-episode; the recording is discarded and the claim released", self.name)
            self.link.release(claim_id)
            return
        ep = d.app.ep  # type: ignore[union-attr]
        t = time.thread_time()
        try:
            recording = self.stepper.call(d.review)
        except StepperStopped:
            self.link.release(claim_id)  # stopped before the recording was finished: nothing was queued
            raise
        self.cpu_s["review"] += time.thread_time() - t
        ep_after = d.app.ep  # type: ignore[union-attr]
        if recording is None:
            log.info("%s: episode %d discarded (%s); claim released", self.name, d.episodes,
                     ep.discard_reason or ep.stop_reason)
            self.link.release(claim_id)
            return
        t = time.thread_time()
        sha = self.link.submit(claim_id, recording)
        self.cpu_s["outbox"] += time.thread_time() - t
        d.app.uploaded()  # type: ignore[union-attr]
        self.submitted.append(sha)
        seen = f" (boundary from {backbone[0]})" if backbone is not None else ""
        log.info("%s: episode %d %s%s %s %.1f s (world %d) -> outbox %s", self.name, d.episodes, req["policy"], seen,
                 ep_after.stop_reason, (ep.ended_ns - ep.started_ns) / 1e9, d.world_seed, sha[:12])
