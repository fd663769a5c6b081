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

from dataclasses import asdict, dataclass, field
from typing import Any

from bus.envelope import Event
from contracts.learner import change_of
from contracts.motors import MIN_EPISODES, OFF_FLEET, motors

STREAMS = ("gateway", "registry", "learner")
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
    handler = _HANDLERS[ev.stream].get(ev.type)
    if handler is None:
        v.unknown += 1
    else:
        try:
            handler(v, ev)
        except (KeyError, TypeError, ValueError, AttributeError):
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


def _user_added(v: View, ev: Event) -> None:
    v.workers.setdefault(ev.body["name"], Worker())


def _user_disabled(v: View, ev: Event) -> None:
    v.workers.setdefault(ev.body["name"], Worker()).disabled = ev.type == "user.disabled"


def _request_created(v: View, ev: Event) -> None:
    b = ev.body
    v.requests[b["request_id"]] = RequestView(b["request_id"], b["policy"], b["task"], list(b["users"]),
                                              b["episodes"], ev.time_ns, b["expires_ns"])


def _request_ended(v: View, ev: Event) -> None:
    req = v.requests[ev.body["request_id"]]
    _end(v, req, ev.type.split(".", 1)[1], ev.time_ns)


def _end(v: View, req: RequestView, status: str, now_ns: int) -> None:
    req.status = status
    req.ended_ns = now_ns
    for cid in req.claims:
        v.claims.pop(cid, None)
    req.claims.clear()


def _claimed(v: View, ev: Event) -> None:
    b = ev.body
    v.requests[b["request_id"]].claims[b["claim_id"]] = {"user": b["user"], "robot": b["robot"]}
    v.claims[b["claim_id"]] = b["request_id"]


def _claim_gone(v: View, ev: Event) -> None:
    _release(v, ev.body["claim_id"])


def _release(v: View, claim_id: str) -> None:
    rid = v.claims.pop(claim_id, None)
    if rid is not None:
        v.requests[rid].claims.pop(claim_id, None)


def _episode(v: View, ev: Event) -> None:
    b = ev.body
    accepted = ev.type == "episode.accepted"
    w = v.workers.setdefault(b["user"], Worker())
    w.last_ns = ev.time_ns
    _release(v, b["claim_id"])
    if accepted:
        w.recordings += 1
        w.total_s += b["duration_s"]
        req = v.requests.get(b["request_id"])
        if req is not None:
            req.done += 1
            if req.done >= req.episodes:
                _end(v, req, "closed", ev.time_ns)
    else:
        w.rejected += 1
    _bounded(v.recent, MAX_RECENT, {
        "time_ns": ev.time_ns, "user": b["user"], "robot": b["robot"], "accepted": accepted, "reason": b["reason"],
        "mode": b["mode"], "policy_version": b["policy_version"], "stop_reason": b["stop_reason"],
        "duration_s": b["duration_s"]})
    _bounded(v.uploads, WINDOW, (accepted, accepted and b["stop_reason"] == "goal_reached"))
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


def _published(v: View, ev: Event) -> None:
    b = ev.body
    v.versions[b["version"]] = PolicyVersion(b["version"], b["kind"], b["parent"], b["episodes"], b["steps"],
                                             dict(b["figures"]), b["note"], ev.time_ns)


def _live(v: View, ev: Event) -> None:
    v.live[ev.body["kind"]] = ev.body["version"]


_GATEWAY = {
    "user.added": _user_added, "user.disabled": _user_disabled, "user.enabled": _user_disabled,
    "user.password_changed": lambda v, ev: None,
    "request.created": _request_created, "request.cancelled": _request_ended, "request.expired": _request_ended,
    "request.claimed": _claimed, "claim.released": _claim_gone, "claim.expired": _claim_gone,
    "claim.renewed": lambda v, ev: None,  # a lease renewal changes nothing the page shows
    "episode.accepted": _episode, "episode.rejected": _episode,
}
_REGISTRY = {"version.published": _published, "version.promoted": _live, "version.rolled_back": _live}


def _learned(v: View, ev: Event) -> None:
    b = ev.body
    ratios = v.motors.setdefault(f"{b['user']}/{b['robot']}", [])
    if b.get("wheel_ratio") is not None:  # none: the episode drove too little to measure (or predates it)
        _bounded(ratios, MAX_RATIOS, float(b["wheel_ratio"]))


def _trained(v: View, ev: Event) -> None:
    b = ev.body
    v.made[b["version"]] = {"change": change_of(b), "wheel_scale": b.get("wheel_scale")}


_LEARNER = {"episode.learned": _learned, "version.trained": _trained,
            "request.opened": lambda v, ev: None}  # the gateway's request.created shows it
_HANDLERS = {"gateway": _GATEWAY, "registry": _REGISTRY, "learner": _LEARNER}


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
