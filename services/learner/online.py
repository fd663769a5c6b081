"""The learner online: fine-tunes the live policy on the fleet's accepted episodes while it drives.

    python -m services.learner.online --data DATA [--publish-every K] [--seed S]

Three threads around the pure core of services/learner/domain.py:
  follow   reads the gateway's journal from where the learner's own journal stands (bus.follower: woken
           by each `episode.accepted`, and a resync every RESYNC_S), fetches each accepted recording not
           learned yet, turns it into transitions with the same code as pretraining
           (services.learner.transitions), records `episode.learned` (durable) and adds them to the
           replay buffer. A restarted learner refills the buffer from the recordings it had learned,
           so nothing acknowledged is lost.
  train    SAC updates on the buffer, at most `updates_per_transition` per fleet transition (so
           collection and learning run side by side without the learner starving the robots). It
           starts from the shipped pretrained networks (critic included), the critic alone for
           `critic_warmup` updates (the fleet's dynamics are not the pretraining's). Every
           `publish_every` learned episodes: export to ONNX, evaluate on held-out worlds of the
           fleet's distribution, publish to the registry with those figures, promote it when it
           is significantly better than the live version on the same worlds (a sign test on the
           worlds where they differ, `improves`), and open a request for it. Versions carry the
           fleet's wheel scale, measured from the recordings' motors (services.learner.calibration);
           once the scale is known, or has moved, the live version is also published again with it
           (`recalibrated`), promoted on the same test.
  worker   the ServiceShell's: the journal, `fleet/cmd/learner/status`, the journal queryable.

On a site with no live control policy it first publishes the shipped pretrained one (version 0 of
the learning curve: the zero-shot figures).
"""

from __future__ import annotations

import argparse
import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
import zenoh

from bus import client, keys, policies
from bus.envelope import Event
from bus.errors import FleetError
from bus.follower import Follower
from bus.journal import Journal
from bus.runner import exit_process, service_main
from bus.service import ServiceShell, new_command_id
from bus.site import Site
from contracts import motors as M
from contracts.gateway import GATEWAY, CancelRequest, CreateRequest, EpisodeAccepted
from contracts.learner import Learn, RecordOpened, RecordTrained
from contracts.policy.observations import ObsSpec
from contracts.policy.waypoints import config_for
from contracts.policy.worlds import WorldPlan
from services.learner import PRETRAINED
from services.learner import calibration as C
from services.learner import evaluate as E
from services.learner.domain import DOMAIN, STREAM
from services.learner.export import OnnxPolicy, export_onnx
from services.learner.replay import ReplayBuffer
from services.learner.sac import SAC
from services.learner.transitions import Transitions, from_recording, of_recording, unusable
from sim.envspec import split_seeds

NAME = "learner"
RESYNC_S = 2.0  # the gateway's journal tail is read this often, episodes heard accepted or not
log = logging.getLogger(NAME)
T = TypeVar("T")


@dataclass
class OnlineConfig:
    publish_every: int = 20  # K: learned episodes between versions
    updates_per_transition: float = 1.0  # gradient updates per fleet transition, at most
    critic_warmup: int = 1000  # updates of the critics alone, starting from pretraining
    bc_weight: float = 2.0  # SACConfig.bc_weight: without it the first fine-tuned versions fall well below the live one
    min_transitions: int = 1000  # in the buffer before any update
    buffer_size: int = 200_000
    eval_episodes: int = 100  # held-out worlds per version (~0.05 s each)
    eval_first: int = 900_000_000  # offset in the eval split: the fleet draws its worlds at random from all of it
    request_episodes: int = 10_000  # per request; a new version opens a new one
    promote: str = "better"  # better: when it is significantly better than the live version (`improves`); always
    promote_p: float = 0.1  # the sign test's level
    calibration_episodes: int = M.MIN_EPISODES  # episodes that measured the motors before the wheel scale is used
    scale_tolerance: float = 0.03  # a wheel scale this close to the live one's is no reason to recalibrate
    seed: int = 0
    threads: int = 1
    # held-out episodes drive toward waypoints as the fleet does (robots.sim --waypoints); unset: as the
    # policy was trained (ObsSpec.guided)
    waypoints: bool | None = None


class Stopped(Exception):
    """The learner is stopping: a thread waiting for its own command's answer gives up."""


def load_sac(path: Path) -> tuple[SAC, ObsSpec]:
    """A SAC from a shipped sac.pt (networks only) or the learner's own checkpoint (with its optimiser)."""
    ckpt = torch.load(path, weights_only=False)
    return SAC.from_checkpoint(ckpt["sac"]), ObsSpec(**ckpt["obs"])


def as_driven(spec: ObsSpec, cfg: OnlineConfig) -> ObsSpec:
    """The spec of the policy the learner fine-tunes: its own, or where the fleet is told how to drive
    (`waypoints` set, as `fleet demo` passes it to robots and learner alike) that way, so that its
    versions say what they were trained on."""
    return spec if cfg.waypoints is None else replace(spec, toward="waypoints" if cfg.waypoints else "goal")


def heldout_seeds(cfg: OnlineConfig) -> list[int]:
    return split_seeds("eval", cfg.eval_episodes, first=cfg.eval_first)


@dataclass(frozen=True)
class Heldout:
    """A version on the held-out worlds of the fleet's distribution (contracts.policy.worlds: unseen
    layouts, noisy actuation and tracking): its figures, and which worlds it succeeded on."""

    figures: dict[str, float]
    successes: tuple[bool, ...]


def heldout(policy: E.Policy, spec: ObsSpec, cfg: OnlineConfig) -> Heldout:
    plan = WorldPlan()
    eps = E.episodes(policy, spec, heldout_seeds(cfg), plan.ranges, gaps=plan.gaps,
                     waypoints=config_for(spec, cfg.waypoints))
    return Heldout(E.summary(eps), tuple(e["success"] == 1.0 for e in eps))


@dataclass(frozen=True)
class Live:
    """The live control version as the learner knows it: its held-out figures and its model."""

    version: str
    heldout: Heldout
    model: bytes


def improves(new: Heldout, live: Heldout, p: float) -> bool:
    """A one-sided sign test on the held-out worlds that the two versions decide differently (the
    worlds and their gap noise are the same for both): the new version wins significantly more of
    them than it loses (probability at most `p` under "as good as the live one"). A few more
    successes than the live version is no evidence: versions promoted on that alone were as often
    worse as better on other worlds."""
    test = E.paired(new.successes, live.successes)
    return test["wins"] > test["losses"] and test["p_better"] <= p


def persist(call: Callable[[], T], stop: threading.Event, what: str, first_wait_s: float = 1.0) -> T:
    """`call`, asked again until it is answered. Silence (`unavailable`) is a service down, restarting
    or too busy to answer in time, and a learner that gave up there would stop learning for good: it
    waits (1 s, doubling to 30 s) instead. Other errors are raised; Stopped once stopping. Only for
    calls that are safe to repeat: a command with a fixed command_id (answered once), a read."""
    wait = first_wait_s
    while True:
        try:
            return call()
        except FleetError as e:
            if e.code != "unavailable":
                raise
            log.warning("%s: %s; asking again in %.0f s", what, e, wait)
        if stop.wait(wait):
            raise Stopped
        wait = min(30.0, wait * 2)


class LearnerShell(ServiceShell):
    def __init__(self, site: Site, session: zenoh.Session, cfg: OnlineConfig):
        folder = site.service_dir(NAME)
        super().__init__(NAME, DOMAIN, session, Journal.open(folder / "journal", STREAM))
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.cfg, self.folder = cfg, folder
        own = folder / "sac.pt"
        self.sac, spec = load_sac(own if own.exists() else PRETRAINED / "sac.pt")
        self.spec = as_driven(spec, cfg)
        self.sac.config.bc_weight = cfg.bc_weight
        self.critic_only = 0 if own.exists() else cfg.critic_warmup
        self.buffer = ReplayBuffer(cfg.buffer_size, self.spec.dim, seed=cfg.seed)
        # The buffer, between follow and train. What was learned (episodes, transitions, wheel ratios, the
        # gateway seq, versions, the request) is read from the folded state, never copied beside it.
        self.lock = threading.Lock()
        s = self.state  # read before the worker thread runs
        self.updates = s.versions[-1].updates if s.versions else 0  # the train thread's, recorded per version
        self.live: Live | None = None
        # the wheel scale of each version: the learner's own, and the live one's as fetched from the registry
        self.scales = {v.version: v.scale for v in s.versions if v.wheel_scale is not None}
        self.follower: Follower | None = None
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        super().start()
        # made here, not in __init__: service_main hands the shell its `stop` after building it
        self.follower = Follower(self.session, "gateway", self._accepted, lambda: self.state.gateway_seq,
                                 types=(EpisodeAccepted.TYPE,), stop=self.stop, resync_s=RESYNC_S, name=NAME)
        for target in (self.follow, self.train):
            t = threading.Thread(target=self._guard, args=(target,), name=f"{NAME}-{target.__name__}", daemon=True)
            t.start()
            self._threads.append(t)

    def _guard(self, target: Any) -> None:
        try:
            target()
        except Stopped:
            pass
        except Exception:
            log.exception("%s failed; the learner stops", target.__name__)
            self.stop.set()

    def _answer(self, future: Future[Any]) -> Any:
        """The answer of one of our own commands; the worker thread ends on stop, leaving it unanswered."""
        while True:
            try:
                return future.result(timeout=0.5)
            except FutureTimeout:
                if self.stop.is_set():
                    raise Stopped from None

    # ---- follow: accepted episodes -> transitions ----
    def follow(self) -> None:
        self._refill()
        assert self.follower is not None
        self.follower.run()  # an exception from _accepted ends it, and the learner (_guard)

    def _accepted(self, ev: Event) -> None:
        ep = GATEWAY.decode_as(ev, EpisodeAccepted)
        if ep.sha not in self.state.learned:
            self._learn(ep, ev.seq)

    def _recording(self, sha: str) -> bytes:
        # durable at the gateway once accepted: silence is the gateway down or busy, never "gone"
        return persist(lambda: client.fetch(self.session, keys.blob(sha)), self.stop, f"recording {sha[:12]}")

    def _transitions_of(self, blob: bytes, version: str) -> Transitions | None:
        scale = self.scales.get(version, (1.0, 1.0))
        tr = of_recording(blob, self.spec, self.sac.config.returns(), scale)
        if tr is None and (steps := from_recording(blob)) is not None:
            # e.g. robots told --no-waypoints beside a learner that was not (fleet demo tells both)
            log.warning("a %s episode gives nothing to learn: %s", version, unusable(steps, self.spec))
        return tr

    def _learn(self, ep: EpisodeAccepted, gateway_seq: int) -> None:
        blob = self._recording(ep.sha)
        tr = self._transitions_of(blob, ep.policy_version)
        ratio = C.recording_ratio(blob)
        n = len(tr) if tr is not None else 0
        learned = Learn(sha=ep.sha, gateway_seq=gateway_seq, user=ep.user, robot=ep.robot,
                        policy_version=ep.policy_version, stop_reason=ep.stop_reason, steps=ep.steps, transitions=n,
                        wheel_ratio=ratio)
        self._answer(self.submit(learned, command_id=f"learn-{ep.sha[:32]}"))
        if tr is not None and n:
            with self.lock:
                self.buffer.add(tr)

    def _refill(self) -> None:
        learned = [e for e in self.state.learned.values() if e.transitions]
        for e in learned[-(self.cfg.buffer_size // 200):]:  # about what the ring can hold
            tr = self._transitions_of(self._recording(e.sha), e.policy_version)
            if tr is not None:
                with self.lock:
                    self.buffer.add(tr)
        if learned:
            log.info("replay buffer refilled from %d learned episodes: %d transitions", len(learned), len(self.buffer))

    # ---- train: SAC updates, versions ----
    def train(self) -> None:
        self._bootstrap()
        losses: dict[str, torch.Tensor] = {}
        while not self.stop.is_set():
            owed = int(self.cfg.updates_per_transition * self.state.transitions) - self.updates
            with self.lock:
                ready = len(self.buffer) >= self.cfg.min_transitions
            if ready and owed > 0:
                for _ in range(min(owed, 64)):
                    with self.lock:
                        batch = self.buffer.sample(self.sac.config.batch_size)
                    losses = self.sac.update(*batch, train_actor=self.critic_only <= 0)
                    self.critic_only -= 1
                    self.updates += 1
            else:
                self.stop.wait(0.2)
            self._recalibrate()
            if self.state.since_last_version() >= self.cfg.publish_every and self.critic_only <= 0:
                self._publish(losses)

    def _heldout(self, policy: E.Policy) -> Heldout:
        """`heldout`, given up at the next step once the learner is stopping (100 episodes take 10-20 s:
        longer than a SIGTERM's grace); a version half-measured is not published."""

        def act(obs: np.ndarray) -> np.ndarray:
            if self.stop.is_set():
                raise Stopped
            return policy(obs)

        return heldout(act, self.spec, self.cfg)

    def _bootstrap(self) -> None:
        """The live version and its held-out figures (measured again, for the paired promotion
        test); on an empty site, the shipped policy made live."""
        def ask() -> dict[str, Any] | None:
            try:
                return policies.live(self.session, "control", timeout=10)
            except FleetError as e:
                if e.code == "not_found":
                    return None  # an empty site; a registry that is down is waited for, not taken for empty
                raise

        live = persist(ask, self.stop, "the live control version")
        if live is None:
            model = (PRETRAINED / "policy.onnx").read_bytes()
            held = self._heldout(OnnxPolicy(PRETRAINED / "policy.onnx"))
            v = self._publish_model(model, held.figures, parent="", note="the shipped pretrained policy", promote=True)
            live = {"version": v}
        else:
            model = persist(lambda: policies.fetch_model(self.session, live["sha"]), self.stop, "the live model")
            held = self._heldout(self._policy_of(model, "live.onnx"))
        self.live = Live(live["version"], held, model)
        self.scales[self.live.version] = C.scale_of(model)
        log.info("live %s: held-out success %.2f", live["version"], held.figures["success_rate"])
        self._open_request(live["version"])

    def _policy_of(self, model: bytes, name: str) -> OnnxPolicy:
        path = self.folder / name
        path.write_bytes(model)
        return OnnxPolicy(path)

    def _fleet_scale(self) -> tuple[float, float] | None:
        ratio = M.fleet_ratio(self.state.wheel_ratios, self.cfg.calibration_episodes)
        return None if ratio is None else C.wheel_scale(ratio)

    def _recalibrate(self) -> None:
        """The live version with the fleet's wheel scale, published (and promoted on the sign test, as a
        trained version), once the scale is known and whenever it has moved from the live one's and from
        every scale tried so far."""
        assert self.live is not None
        scale = self._fleet_scale()
        if scale is None:
            return
        recalibrated = [v.scale for v in self.state.versions if v.change == "recalibrated"]
        tried = [self.scales[self.live.version], *recalibrated]
        if any(max(abs(a - b) for a, b in zip(scale, t, strict=True)) < self.cfg.scale_tolerance for t in tried):
            return
        model = C.calibrated(self.live.model, scale)
        held = self._heldout(self._policy_of(model, "recalibrated.onnx"))
        note = (f"{self.live.version} with wheel scale ({scale[0]:.3f}, {scale[1]:.3f}): the motors of "
                f"{len(self.state.wheel_ratios)} fleet episodes")
        self._candidate(model, held, note, change="recalibrated")

    def _publish(self, losses: dict[str, torch.Tensor]) -> None:
        path = export_onnx(self.sac.actor, self.spec, self.folder / "candidate.onnx", "ours",
                           reverse_to_turn=self.sac.config.reverse_to_turn)
        self.sac.actor.train()
        assert self.live is not None
        model = C.calibrated(path.read_bytes(), self._fleet_scale() or self.scales[self.live.version])
        held = self._heldout(self._policy_of(model, "candidate.onnx"))
        note = f"fine-tuned online on {self.state.episodes_with_transitions} fleet episodes, {self.updates} updates" + (
            f"; q_loss {float(losses['q_loss']):.3f}" if losses else "")
        self._candidate(model, held, note, change="trained")
        torch.save({"sac": self.sac.checkpoint(), "obs": self.spec.__dict__}, self.folder / "sac.pt")

    def _candidate(self, model: bytes, held: Heldout, note: str, change: str) -> None:
        """Publish a candidate version, promoted when it beats the live one (`improves`)."""
        assert self.live is not None
        promote = self.cfg.promote == "always" or improves(held, self.live.heldout, self.cfg.promote_p)
        v = self._publish_model(model, held.figures, parent=self.live.version, note=note, promote=promote,
                                change=change)
        log.info("%s (%s): held-out success %.2f (live %s %.2f) -> %s", v, change, held.figures["success_rate"],
                 self.live.version, self.live.heldout.figures["success_rate"],
                 "promoted" if promote else "kept unpromoted")
        if promote:
            self.live = Live(v, held, model)
            self._open_request(v)

    def _publish_model(self, model: bytes, figures: dict[str, float], parent: str, note: str, promote: bool,
                       change: str = "trained") -> str:
        spec = {"inputs": {"obs": {"shape": ["N", self.spec.dim], "dtype": "float32"}},
                "outputs": {"wheels": {"shape": ["N", 2], "dtype": "float32"}}}
        s = self.state
        episodes, steps = s.episodes_with_transitions, s.transitions
        body = {"kind": "control", "spec": spec, "parent": parent, "episodes": episodes, "steps": steps,
                "figures": {k: figures[k] for k in (*E.METRICS, "episodes")}, "note": note, "promote": promote}
        cid = new_command_id()  # one id for every try: a publish the registry did but could not answer is not redone
        v = persist(lambda: client.call(self.session, keys.command("registry", "publish"), body, bulk=model,
                                        command_id=cid, timeout=30), self.stop, "publishing a version")
        scale = C.scale_of(model)
        self._answer(self.submit(RecordTrained(version=v["version"], parent=parent, episodes=episodes,
                                               transitions=steps, updates=self.updates, figures=body["figures"],
                                               promoted=promote, change=change, wheel_scale=list(scale))))
        self.scales[v["version"]] = scale
        return str(v["version"])

    def _open_request(self, version: str) -> None:
        """One open request for the live version, for every user; the previous one is cancelled."""
        rid = f"learner-{version}"
        request = self.state.request
        if request and request.request_id == rid:
            return
        create = CreateRequest(request_id=rid, policy=version, task="drive to the goal", users=["*"],
                               episodes=self.cfg.request_episodes, expires_s=30 * 24 * 3600.0)
        try:  # the request id is the version's: asked again, it answers `exists`
            persist(lambda: client.gateway(self.session, create.NAME, create.to_body()), self.stop, f"opening {rid}")
        except FleetError as e:
            if e.code != "exists":
                raise
        if request:
            # drained: robots driving the old version still upload what they started
            old = CancelRequest(request_id=request.request_id, drain=True)
            try:
                persist(lambda: client.gateway(self.session, old.NAME, old.to_body()), self.stop,
                        f"cancelling {old.request_id}")
            except FleetError as e:
                log.info("previous request %s: %s", request.request_id, e)
        self._answer(self.submit(RecordOpened(request_id=rid, policy_version=version)))

    def close(self) -> None:
        self.stop.set()
        if self.follower is not None:
            self.follower.close()  # wakes it; its thread is ours, joined below
        for t in self._threads:
            t.join(30)
        super().close()


def config_of(args: argparse.Namespace) -> OnlineConfig:
    return OnlineConfig(**{f.name: getattr(args, f.name) for f in fields(OnlineConfig)})


def add_arguments(p: argparse.ArgumentParser) -> None:
    for f in fields(OnlineConfig):
        flag = f"--{f.name.replace('_', '-')}"
        if f.type in ("bool", "bool | None"):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
            continue
        choices = ("better", "always") if f.name == "promote" else None
        p.add_argument(flag, type=type(f.default), default=f.default, choices=choices)


def main(argv: list[str] | None = None) -> int:
    def build(site: Site, session: zenoh.Session, args: argparse.Namespace) -> ServiceShell:
        return LearnerShell(site, session, config_of(args))

    return service_main(NAME, build, add_arguments, argv)


if __name__ == "__main__":
    exit_process(main())
