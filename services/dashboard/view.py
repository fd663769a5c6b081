"""The dashboard's functional core: its view as a pure fold over the streams it follows and presence.

    apply(view, event) -> view                       gateway, registry and learner events, each applied once
    presence(view, kind, ident, alive, now_ns) -> view   liveliness of robots and services
    snapshot(view) -> dict                           what the page shows (JSON)

The view is a read model: it never decides anything, so an event type it does not know, or a
body it cannot read, is counted and otherwise skipped (a newer writer must not take the dashboard
down), and an event at
or below the stream's last applied seq is a duplicate and changes nothing. Events must arrive in
seq order per stream: `services.dashboard.order.Reorder` holds back those that come early.
Like the services' folds, `apply` updates the view it is given and returns it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from bus.envelope import Event
from contracts import gateway as gw
from contracts.event import Fact, MalformedEvent, Stream
from contracts.learner import LEARNER, EpisodeLearned, RequestOpened, VersionTrained
from contracts.motors import MIN_EPISODES, OFF_FLEET, motors
from contracts.registry import REGISTRY, VersionPromoted, VersionPublished, VersionRolledBack

FOLLOWED: Mapping[str, Stream] = {s.name: s for s in (gw.GATEWAY, REGISTRY, LEARNER)}
STREAMS = tuple(FOLLOWED)
WINDOW = 20  # uploads in each rolling rate of the episode curve
MAX_POINTS = 500  # points kept of the episode curve (each snapshot carries them all)
MAX_RECENT = 15  # recent episodes listed
MAX_CLOSED = 10  # finished requests listed
MAX_RATIOS = 200  # wheel gain ratios kept per robot (its latest episodes)


@dataclass
class RequestView:
    request_id: str
    policy: str
    task: str
    users: list[str]
    episodes: int
    created_ns: int
    expires_ns: int
    status: str = "open"  # open | closed | cancelled | expired
    done: int = 0
    claims: dict[str, dict[str, str]] = field(default_factory=dict)  # claim id -> {user, robot}
    ended_ns: int = 0

    def free(self) -> int:
        return self.episodes - self.done - len(self.claims) if self.status == "open" else 0


@dataclass
class Worker:
    recordings: int = 0  # accepted recordings
    total_s: float = 0.0  # their total length
    rejected: int = 0
    disabled: bool = False
    last_ns: int = 0


@dataclass
class PolicyVersion:
    version: str
    kind: str
    parent: str
    episodes: int
    steps: int
    figures: dict[str, float]
    note: str
    created_ns: int


@dataclass
class View:
    seq: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STREAMS, 0))  # last applied per stream
    robots: dict[str, int] = field(default_factory=dict)  # "<user>/<robot>" -> online since (ns)
    services: dict[str, int] = field(default_factory=dict)  # name -> online since (ns)
    requests: dict[str, RequestView] = field(default_factory=dict)
    claims: dict[str, str] = field(default_factory=dict)  # active claim id -> request id
    workers: dict[str, Worker] = field(default_factory=dict)
    recent: list[dict[str, Any]] = field(default_factory=list)  # newest last
    versions: dict[str, PolicyVersion] = field(default_factory=dict)  # in publish order
    live: dict[str, str] = field(default_factory=dict)  # kind -> live version
    # the learner's: how each version came about ({change, wheel_scale}), each robot's motor ratios
    made: dict[str, dict[str, Any]] = field(default_factory=dict)
    motors: dict[str, list[float]] = field(default_factory=dict)  # "<user>/<robot>" -> ratios, latest last
    uploads: list[tuple[bool, bool]] = field(default_factory=list)  # last WINDOW (accepted, goal reached)
    curve: list[dict[str, Any]] = field(default_factory=list)  # one point per upload, last MAX_POINTS
    uploads_total: int = 0
    unknown: int = 0  # events of types this view does not know
    malformed: int = 0  # events it could not read
    updated_ns: int = 0


# ---- the fold ----------------------------------------------------------------------------------

def apply(v: View, ev: Event) -> View:
    """Applies one event of a followed stream; a duplicate (seq already applied) is a no-op."""
    last = v.seq.get(ev.stream)
    if last is None or ev.seq <= last:
        return v
    if ev.seq != last + 1:
        raise ValueError(f"{ev.stream} event seq {ev.seq} arrived after {last}: reorder first (order.Reorder)")
    contract = FOLLOWED[ev.stream]
    handler = _HANDLERS.get(contract.types.get(ev.type))  # type: ignore[arg-type]
    if handler is None:
        v.unknown += 1
    else:
        try:
            handler(v, contract.decode(ev), ev)
        except (MalformedEvent, KeyError, TypeError, ValueError, AttributeError):
            # A body this view cannot read (or one that names what it never saw): the page shows it
            # counted rather than stopping at it; the writer's own fold is the authority.
            v.malformed += 1
    v.seq[ev.stream] = ev.seq
    v.updated_ns = max(v.updated_ns, ev.time_ns)
    return v


def presence(v: View, kind: str, ident: str, alive: bool, now_ns: int) -> View:
    """A liveliness token of `fleet/live/<kind>/<ident>` appeared (alive) or went away."""
    table = v.robots if kind == "robot" else v.services if kind == "service" else None
    if table is None:
        return v
    if alive:
        table.setdefault(ident, now_ns)
    else:
        table.pop(ident, None)
    return v


def _user_added(v: View, f: gw.UserAdded, ev: Event) -> None:
    v.workers.setdefault(f.name, Worker())


def _user_disabled(v: View, f: gw.UserDisabled | gw.UserEnabled, ev: Event) -> None:
    v.workers.setdefault(f.name, Worker()).disabled = isinstance(f, gw.UserDisabled)


def _request_created(v: View, f: gw.RequestCreated, ev: Event) -> None:
    v.requests[f.request_id] = RequestView(f.request_id, f.policy, f.task, list(f.users), f.episodes, ev.time_ns,
                                           f.expires_ns)


def _request_ended(v: View, f: gw.RequestCancelled | gw.RequestExpired, ev: Event) -> None:
    _end(v, v.requests[f.request_id], "cancelled" if isinstance(f, gw.RequestCancelled) else "expired", ev.time_ns)


def _end(v: View, req: RequestView, status: str, now_ns: int) -> None:
    req.status = status
    req.ended_ns = now_ns
    for cid in req.claims:
        v.claims.pop(cid, None)
    req.claims.clear()


def _claimed(v: View, f: gw.RequestClaimed, ev: Event) -> None:
    v.requests[f.request_id].claims[f.claim_id] = {"user": f.user, "robot": f.robot}
    v.claims[f.claim_id] = f.request_id


def _claim_gone(v: View, f: gw.ClaimReleased | gw.ClaimExpired, ev: Event) -> None:
    _release(v, f.claim_id)


def _release(v: View, claim_id: str) -> None:
    rid = v.claims.pop(claim_id, None)
    if rid is not None:
        v.requests[rid].claims.pop(claim_id, None)


def _episode(v: View, f: gw.Upload, ev: Event) -> None:
    accepted = isinstance(f, gw.EpisodeAccepted)
    w = v.workers.setdefault(f.user, Worker())
    w.last_ns = ev.time_ns
    _release(v, f.claim_id)
    if accepted:
        w.recordings += 1
        w.total_s += f.duration_s
        req = v.requests.get(f.request_id)
        if req is not None:
            req.done += 1
            if req.done >= req.episodes:
                _end(v, req, "closed", ev.time_ns)
    else:
        w.rejected += 1
    _bounded(v.recent, MAX_RECENT, {
        "time_ns": ev.time_ns, "user": f.user, "robot": f.robot, "accepted": accepted, "reason": f.reason,
        "mode": f.mode, "policy_version": f.policy_version, "stop_reason": f.stop_reason,
        "duration_s": f.duration_s})
    _bounded(v.uploads, WINDOW, (accepted, accepted and f.stop_reason == "goal_reached"))
    v.uploads_total += 1
    accepted_n = sum(a for a, _ in v.uploads)
    _bounded(v.curve, MAX_POINTS, {
        "n": v.uploads_total, "time_ns": ev.time_ns,
        "acceptance": accepted_n / len(v.uploads),
        "goal_rate": sum(g for _, g in v.uploads) / accepted_n if accepted_n else 0.0,
    })


def _bounded(items: list[Any], keep: int, item: Any) -> None:
    """Appends in place and keeps the last `keep` (a replay of a long journal copies nothing)."""
    items.append(item)
    del items[:-keep]


def _published(v: View, f: VersionPublished, ev: Event) -> None:
    v.versions[f.version] = PolicyVersion(f.version, f.kind, f.parent, f.episodes, f.steps, dict(f.figures), f.note,
                                          ev.time_ns)


def _live(v: View, f: VersionPromoted | VersionRolledBack, ev: Event) -> None:
    v.live[f.kind] = f.version


def _learned(v: View, f: EpisodeLearned, ev: Event) -> None:
    ratios = v.motors.setdefault(f"{f.user}/{f.robot}", [])
    if f.wheel_ratio is not None:  # none: the episode drove too little to measure (or predates it)
        _bounded(ratios, MAX_RATIOS, f.wheel_ratio)


def _trained(v: View, f: VersionTrained, ev: Event) -> None:
    v.made[f.version] = {"change": f.made, "wheel_scale": f.wheel_scale}


def _nothing(v: View, f: Fact, ev: Event) -> None:
    """An event the page shows nothing of."""


_HANDLERS: Mapping[type[Fact], Callable[[View, Any, Event], None]] = {
    gw.UserAdded: _user_added, gw.UserDisabled: _user_disabled, gw.UserEnabled: _user_disabled,
    gw.PasswordChanged: _nothing,
    gw.RequestCreated: _request_created, gw.RequestCancelled: _request_ended, gw.RequestExpired: _request_ended,
    gw.RequestClaimed: _claimed, gw.ClaimReleased: _claim_gone, gw.ClaimExpired: _claim_gone,
    gw.ClaimRenewed: _nothing,  # a lease renewal changes nothing the page shows
    gw.EpisodeAccepted: _episode, gw.EpisodeRejected: _episode,
    VersionPublished: _published, VersionPromoted: _live, VersionRolledBack: _live,
    EpisodeLearned: _learned, VersionTrained: _trained,
    RequestOpened: _nothing,  # the gateway's request.created shows it
}


# ---- what the page shows -----------------------------------------------------------------------

def snapshot(v: View) -> dict[str, Any]:
    """The view as JSON for the page: sorted lists, derived counts, no internal bookkeeping."""
    reqs = list(v.requests.values())
    by_status: dict[str, int] = {}
    for r in reqs:
        by_status[r.status] = by_status.get(r.status, 0) + 1
    robot_claims = {f"{c['user']}/{c['robot']}": rid for rid in set(v.claims.values())
                    for c in v.requests[rid].claims.values()}
    finished = sorted((r for r in reqs if r.status != "open"), key=lambda r: r.ended_ns)[-MAX_CLOSED:]
    return {
        "seq": dict(v.seq),
        "updated_ns": v.updated_ns,
        "robots": [{"id": rid, "user": rid.split("/", 1)[0], "robot": rid.split("/", 1)[-1], "since_ns": t,
                    "request_id": robot_claims.get(rid, "")} for rid, t in sorted(v.robots.items())],
        "services": [{"name": n, "since_ns": t} for n, t in sorted(v.services.items())],
        "requests": {
            "counts": by_status,
            "open": [_request_json(r) for r in sorted(reqs, key=lambda r: r.created_ns) if r.status == "open"],
            "finished": [_request_json(r) for r in reversed(finished)],
        },
        "workers": [{"user": u, **asdict(w)} for u, w in sorted(v.workers.items())],
        "recent": list(reversed(v.recent)),
        "policies": {
            "live": dict(v.live),
            "versions": [{**asdict(p), "live": v.live.get(p.kind) == p.version, **v.made.get(p.version, {})}
                         for p in v.versions.values()],
        },
        "motors": _motors(v),
        "curve": {
            "policy": [{"version": p.version, "episodes": p.episodes, "steps": p.steps, "figures": p.figures,
                        "live": v.live.get(p.kind) == p.version}
                       for p in v.versions.values() if p.kind == "control"],
            "episodes": list(v.curve),
            "window": WINDOW,
        },
        "unknown_events": v.unknown,
        "malformed_events": v.malformed,
    }


def _motors(v: View) -> dict[str, Any]:
    fleet, robots = motors(v.motors, MIN_EPISODES)
    return {"fleet_ratio": fleet, "tolerance": OFF_FLEET, "robots": [{"id": rid, **r} for rid, r in robots.items()]}


def _request_json(r: RequestView) -> dict[str, Any]:
    return {"request_id": r.request_id, "policy": r.policy, "task": r.task, "users": r.users,
            "episodes": r.episodes, "done": r.done, "claimed": len(r.claims), "free": r.free(), "status": r.status,
            "claims": [dict(c) for c in r.claims.values()], "created_ns": r.created_ns, "expires_ns": r.expires_ns}
