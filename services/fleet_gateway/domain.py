"""The gateway's functional core: its state, the fold over its events, and its command handlers.

Does what the paper's Firebase did: users (Auth), recording requests with exclusive claims
(Firestore + real-time listeners), episode ingest and its checks (Cloud Functions), stats per worker.
No I/O here: the shell stores blobs, hashes passwords and reads the clock before `decide`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from bus.domain import Answer, Command, CommandSpec, Decision, Draft, causation
from bus.envelope import Event
from bus.errors import FleetError
from bus.keys import NAME_RE
from bus.schema import Field, in_range, one_of

STREAM = "gateway"
ALL_USERS = "*"
DEFAULT_LEASE_S = 120.0
# A recording on a lapsed claim is still taken this long after its lease's end; after it the claim
# is forgotten (and the upload refused as `no_claim`), so that the state does not keep every claim
# of every robot that never came back.
LAPSED_KEEP_S = 7 * 24 * 3600.0
MAX_UPLOAD_BYTES = 64 << 20
SECRET_FIELDS = ("salt", "password_hash", "bus_key")  # kept in the journal, never shown or sent


def _name(v: str) -> str | None:
    return None if NAME_RE.match(v) else "must be 1-64 of a-z 0-9 _ . - starting with a letter or digit"


def _users(v: list) -> str | None:
    bad = [u for u in v if not isinstance(u, str) or (u != ALL_USERS and not NAME_RE.match(u))]
    if not v:
        return "name at least one user, or '*'"
    return f"not user names: {bad[:5]}" if bad else None


@dataclass
class User:
    name: str
    salt: str
    password_hash: str
    bus_key: str
    created_ns: int
    disabled: bool = False


@dataclass
class Claim:
    claim_id: str
    request_id: str
    user: str
    robot: str
    claimed_ns: int
    lease_until_ns: int


@dataclass
class Request:
    request_id: str
    policy: str  # "teleop", or a policy version the robots run
    task: str
    users: list[str]
    episodes: int
    lease_s: float
    created_ns: int
    expires_ns: int
    status: str = "open"  # open | closed | cancelled | expired
    done: int = 0
    claims: dict[str, Claim] = field(default_factory=dict)

    def free(self) -> int:
        return self.episodes - self.done - len(self.claims) if self.status == "open" else 0

    def permits(self, user: str) -> bool:
        return ALL_USERS in self.users or user in self.users

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        d["claims"] = len(self.claims)
        d["free"] = self.free()
        return d


@dataclass
class Episode:
    sha: str
    user: str
    robot: str
    request_id: str
    claim_id: str
    accepted: bool
    reason: str  # why rejected; "" when accepted
    mode: str
    policy_version: str
    stop_reason: str
    duration_s: float
    steps: int
    size: int
    time_ns: int


@dataclass
class WorkerStats:
    recordings: int = 0  # accepted recordings
    total_s: float = 0.0  # their total length
    accepted: int = 0
    rejected: int = 0


@dataclass
class GatewayState:
    users: dict[str, User] = field(default_factory=dict)
    requests: dict[str, Request] = field(default_factory=dict)
    claims: dict[str, str] = field(default_factory=dict)  # active claim id -> request id
    # Claims that ended without an upload or a release (the lease ran out, the request closed or was
    # cancelled): a recording made on one still arrives, from a robot that was offline or killed.
    # In the order they lapsed; each kept for LAPSED_KEEP_S after its lease's end.
    lapsed: dict[str, Claim] = field(default_factory=dict)
    episodes: dict[str, Episode] = field(default_factory=dict)
    stats: dict[str, WorkerStats] = field(default_factory=dict)

    def permitted_users(self, req: Request) -> list[str]:
        names = self.users if ALL_USERS in req.users else req.users
        return sorted(u for u in names if u in self.users and not self.users[u].disabled)


# ---- the fold ----------------------------------------------------------------------------------

def apply(s: GatewayState, ev: Event) -> GatewayState:
    b = ev.body
    t = ev.type
    if t == "user.added":
        s.users[b["name"]] = User(b["name"], b["salt"], b["password_hash"], b["bus_key"], ev.time_ns)
        s.stats.setdefault(b["name"], WorkerStats())
    elif t in ("user.disabled", "user.enabled"):
        s.users[b["name"]].disabled = t == "user.disabled"
    elif t == "user.password_changed":
        u = s.users[b["name"]]
        u.salt, u.password_hash, u.bus_key = b["salt"], b["password_hash"], b["bus_key"]
    elif t == "request.created":
        s.requests[b["request_id"]] = Request(
            b["request_id"], b["policy"], b["task"], list(b["users"]), b["episodes"], b["lease_s"],
            ev.time_ns, b["expires_ns"])
    elif t in ("request.cancelled", "request.expired"):
        req = s.requests[b["request_id"]]
        req.status = t.split(".")[1]
        if not b.get("drain"):  # a drained request keeps its claims until they upload, release or expire
            _drop_claims(s, req, ev.time_ns)
    elif t == "request.claimed":
        c = Claim(b["claim_id"], b["request_id"], b["user"], b["robot"], ev.time_ns, b["lease_until_ns"])
        s.requests[c.request_id].claims[c.claim_id] = c
        s.claims[c.claim_id] = c.request_id
    elif t == "claim.renewed":
        s.requests[s.claims[b["claim_id"]]].claims[b["claim_id"]].lease_until_ns = b["lease_until_ns"]
    elif t == "claim.released":
        _release(s, b["claim_id"])
    elif t == "claim.expired":
        _lapse(s, s.requests[b["request_id"]], b["claim_id"], ev.time_ns)
    elif t in ("episode.accepted", "episode.rejected"):
        accepted = t == "episode.accepted"
        ep = Episode(**{k: b[k] for k in Episode.__dataclass_fields__ if k not in ("accepted", "time_ns")},
                     accepted=accepted, time_ns=ev.time_ns)
        s.episodes[ep.sha] = ep
        st = s.stats.setdefault(ep.user, WorkerStats())
        _release(s, ep.claim_id)
        s.lapsed.pop(ep.claim_id, None)
        if accepted:
            st.accepted += 1
            st.recordings += 1
            st.total_s += ep.duration_s
            req = s.requests[ep.request_id]
            req.done += 1
            if req.done >= req.episodes and req.status == "open":
                req.status = "closed"
                _drop_claims(s, req, ev.time_ns)
        else:
            st.rejected += 1
    else:
        raise ValueError(f"gateway cannot apply unknown event type {t!r}")
    return s


def _release(s: GatewayState, claim_id: str) -> None:
    rid = s.claims.pop(claim_id, None)
    if rid is not None:
        s.requests[rid].claims.pop(claim_id, None)


def _lapse(s: GatewayState, req: Request, claim_id: str, now_ns: int) -> None:
    claim = req.claims.pop(claim_id, None)
    s.claims.pop(claim_id, None)
    if claim is not None:
        s.lapsed[claim_id] = claim
    # the oldest first: the dict is in lapse order, so this stops at the first one still kept
    forget = now_ns - int(LAPSED_KEEP_S * 1e9)
    while s.lapsed:
        oldest = next(iter(s.lapsed.values()))
        if oldest.lease_until_ns >= forget:
            break
        del s.lapsed[oldest.claim_id]


def _drop_claims(s: GatewayState, req: Request, now_ns: int) -> None:
    for cid in list(req.claims):
        _lapse(s, req, cid, now_ns)


def answer(s: GatewayState, ev: Event) -> Any:
    b = ev.body
    t = ev.type
    if t.startswith("user."):
        return {"name": b["name"], "event": t}
    if t.startswith("request.") and t != "request.claimed":
        return s.requests[b["request_id"]].summary()
    if t in ("request.claimed", "claim.renewed"):
        return {"claim_id": b["claim_id"], "request_id": s.claims.get(b["claim_id"], b.get("request_id")),
                "lease_until_ns": b["lease_until_ns"]}
    if t in ("claim.released", "claim.expired"):
        return {"claim_id": b["claim_id"], "event": t}
    if t.startswith("episode."):
        return episode_answer(s.episodes[b["sha"]], s)
    return None


def episode_answer(ep: Episode, s: GatewayState) -> dict[str, Any]:
    return {"sha": ep.sha, "accepted": ep.accepted, "reason": ep.reason, "request_id": ep.request_id,
            "request_status": s.requests[ep.request_id].status}


# ---- commands ----------------------------------------------------------------------------------

def _refuse(code: str, message: str) -> FleetError:
    return FleetError(code, message)


def decide(s: GatewayState, cmd: Command) -> Decision:
    handler = _HANDLERS.get(cmd.name)
    if handler is None:
        raise _refuse("unknown_command", f"the gateway has no command {cmd.name!r}")
    return handler(s, cmd)


def _user_add(s: GatewayState, c: Command) -> Decision:
    b = c.body
    if b["name"] in s.users:
        raise _refuse("exists", f"user {b['name']!r} exists; pick another name")
    return [Draft("user.added", {k: b[k] for k in ("name", "salt", "password_hash", "bus_key")})]


def _known_user(s: GatewayState, c: Command) -> User:
    u = s.users.get(c.body["name"])
    if u is None:
        raise _refuse("not_found", f"no user {c.body['name']!r}; `fleet users list` shows them")
    return u


def _user_disable(s: GatewayState, c: Command) -> Decision:
    u = _known_user(s, c)
    if u.disabled:
        return Answer({"name": u.name, "event": "user.disabled"})
    return [Draft("user.disabled", {"name": u.name})]


def _user_enable(s: GatewayState, c: Command) -> Decision:
    u = _known_user(s, c)
    if not u.disabled:
        return Answer({"name": u.name, "event": "user.enabled"})
    return [Draft("user.enabled", {"name": u.name})]


def _user_password(s: GatewayState, c: Command) -> Decision:
    u = _known_user(s, c)
    return [Draft("user.password_changed", {"name": u.name, **{k: c.body[k] for k in ("salt", "password_hash",
                                                                                       "bus_key")}})]


def _user_list(s: GatewayState, c: Command) -> Decision:
    return Answer([{"name": u.name, "disabled": u.disabled, "created_ns": u.created_ns,
                    **asdict(s.stats.get(u.name, WorkerStats()))} for u in s.users.values()])


def _request_create(s: GatewayState, c: Command) -> Decision:
    b = c.body
    rid = b["request_id"] or c.command_id
    if rid in s.requests:
        raise _refuse("exists", f"request {rid!r} exists; use another request_id")
    unknown = [u for u in b["users"] if u != ALL_USERS and u not in s.users]
    if unknown:
        raise FleetError("invalid", "the request names unknown users; add them first",
                         {"users": f"unknown: {unknown[:5]}"})
    return [Draft("request.created", {
        "request_id": rid, "policy": b["policy"], "task": b["task"], "users": b["users"],
        "episodes": b["episodes"], "lease_s": b["lease_s"],
        "expires_ns": c.now_ns + int(b["expires_s"] * 1e9)})]


def _request_cancel(s: GatewayState, c: Command) -> Decision:
    req = _open_request(s, c.body["request_id"])
    body: dict[str, Any] = {"request_id": req.request_id}
    if c.body.get("drain"):
        body["drain"] = True
    return [Draft("request.cancelled", body)]


def _request_list(s: GatewayState, c: Command) -> Decision:
    status = c.body["status"]
    return Answer([r.summary() for r in s.requests.values() if status in ("", r.status)])


def _open_request(s: GatewayState, rid: str) -> Request:
    req = s.requests.get(rid)
    if req is None:
        raise _refuse("not_found", f"no request {rid!r}")
    if req.status != "open":
        raise _refuse("closed", f"request {rid!r} is {req.status}")
    return req


def _stats(s: GatewayState, c: Command) -> Decision:
    user = c.user or c.body.get("user", "")  # a worker sees only their own
    return Answer({u: asdict(st) for u, st in s.stats.items() if user in ("", u)})


def _status(s: GatewayState, c: Command) -> Decision:
    reqs = list(s.requests.values())
    return Answer({
        "users": len(s.users),
        "requests_open": sum(r.status == "open" for r in reqs),
        "requests_closed": sum(r.status == "closed" for r in reqs),
        "claims_active": len(s.claims),
        "episodes_accepted": sum(e.accepted for e in s.episodes.values()),
        "episodes_rejected": sum(not e.accepted for e in s.episodes.values()),
    })


def _episode_list(s: GatewayState, c: Command) -> Decision:
    user = c.user or c.body.get("user", "")
    return Answer([asdict(e) for e in s.episodes.values() if user in ("", e.user)])


def _requests_for_user(s: GatewayState, c: Command) -> Decision:
    assert c.user
    return Answer([r.summary() for r in s.requests.values() if r.permits(c.user) and r.free() > 0])


def _active_user(s: GatewayState, c: Command) -> User:
    u = s.users.get(c.user or "")
    if u is None or u.disabled:
        raise _refuse("forbidden", f"user {c.user!r} is unknown or disabled")
    return u


def _claim(s: GatewayState, c: Command) -> Decision:
    _active_user(s, c)
    req = _open_request(s, c.body["request_id"])
    if not req.permits(c.user or ""):
        raise _refuse("forbidden", f"request {req.request_id!r} is not for user {c.user!r}")
    if req.free() <= 0:
        raise _refuse("taken", f"request {req.request_id!r} has no free episode; another worker claimed it")
    return [Draft("request.claimed", {
        "claim_id": causation(c), "request_id": req.request_id, "user": c.user, "robot": c.body["robot"],
        "lease_until_ns": c.now_ns + int(req.lease_s * 1e9)})]


def _own_claim(s: GatewayState, c: Command) -> Claim:
    rid = s.claims.get(c.body["claim_id"])
    claim = s.requests[rid].claims[c.body["claim_id"]] if rid else None
    if claim is None or claim.user != c.user:
        raise _refuse("no_claim", f"claim {c.body['claim_id']!r} is not an active claim of {c.user!r}; "
                      f"it was released, lapsed over {LAPSED_KEEP_S / 86400:g} days ago, or was never yours: "
                      "claim the request again")
    return claim


def _renew(s: GatewayState, c: Command) -> Decision:
    claim = _own_claim(s, c)
    lease = s.requests[claim.request_id].lease_s
    return [Draft("claim.renewed", {"claim_id": claim.claim_id, "lease_until_ns": c.now_ns + int(lease * 1e9)})]


def _release_cmd(s: GatewayState, c: Command) -> Decision:
    claim = _own_claim(s, c)
    return [Draft("claim.released", {"claim_id": claim.claim_id, "request_id": claim.request_id})]


def _upload(s: GatewayState, c: Command) -> Decision:
    """Decides on a recording the shell has stored and inspected (body from `prepare_upload`)."""
    b = c.body
    known = s.episodes.get(b["sha"])
    if known is not None and known.user == c.user:
        return Answer({**episode_answer(known, s), "duplicate": True})
    _active_user(s, c)
    lapsed = s.lapsed.get(b["claim_id"])
    claim = lapsed if lapsed is not None and lapsed.user == c.user else _own_claim(s, c)
    if known is not None:
        raise _refuse("duplicate", "another worker uploaded this very recording; record your own episode")
    meta = b["meta"]
    reason = b["rejection"] or ""
    if not reason and meta["user"] != c.user:
        reason = f"the recording names user {meta['user']!r}, not the uploader {c.user!r}"
    if not reason and meta["claim_id"] != claim.claim_id:
        reason = f"the recording is for claim {meta['claim_id']!r}, not {claim.claim_id!r}"
    req = s.requests[claim.request_id]
    if not reason and req.policy != "teleop" and meta["policy_version"] != req.policy:
        reason = f"the request asks for policy {req.policy!r}, the recording ran {meta['policy_version']!r}"
    if not reason and claim is lapsed and req.free() <= 0:
        # Kept (it is stored), not counted: the request went on without this claim.
        reason = (f"late: claim {claim.claim_id!r} had lapsed (its lease ran out, or the request ended) and request "
                  f"{req.request_id!r} ({req.status}) has no free episode left for it")
    body = {
        "sha": b["sha"], "user": c.user, "robot": claim.robot, "request_id": claim.request_id,
        "claim_id": claim.claim_id, "reason": reason, "mode": meta["mode"],
        "policy_version": meta["policy_version"], "stop_reason": meta["stop_reason"],
        "duration_s": (meta["ended_ns"] - meta["started_ns"]) / 1e9, "steps": meta["steps"], "size": b["size"],
    }
    return [Draft("episode.rejected" if reason else "episode.accepted", body)]


def _tick(s: GatewayState, c: Command) -> Decision:
    drafts: list[Draft] = []
    for req in s.requests.values():
        if req.status == "open" and req.expires_ns <= c.now_ns:
            drafts.append(Draft("request.expired", {"request_id": req.request_id}))
            continue
        drafts += [Draft("claim.expired", {"claim_id": cl.claim_id, "request_id": req.request_id})
                   for cl in req.claims.values() if cl.lease_until_ns <= c.now_ns]
    return drafts


_HANDLERS = {
    "user.add": _user_add, "user.disable": _user_disable, "user.enable": _user_enable,
    "user.password": _user_password, "user.list": _user_list,
    "request.create": _request_create, "request.cancel": _request_cancel, "request.list": _request_list,
    "stats": _stats, "status": _status, "episodes": _episode_list,
    "requests": _requests_for_user, "claim": _claim, "renew": _renew, "release": _release_cmd,
    "upload": _upload, "tick": _tick,
}

_EMPTY: dict[str, Field] = {}
_NAME_AND_PASSWORD = {"name": Field(str, check=_name), "password": Field(
    str, max_len=256, check=lambda v: None if len(v) >= 8 else "must have at least 8 characters")}
SERVICE_COMMANDS: dict[str, CommandSpec] = {
    # user.add arrives with a password; the shell's prepare step turns it into salt, hash and bus key.
    "user.add": CommandSpec(_NAME_AND_PASSWORD),
    "user.password": CommandSpec(_NAME_AND_PASSWORD),  # prepared the same way
    "user.disable": CommandSpec({"name": Field(str, check=_name)}),
    "user.enable": CommandSpec({"name": Field(str, check=_name)}),
    "user.list": CommandSpec(_EMPTY),
    "request.create": CommandSpec({
        "request_id": Field(str, required=False, default="", check=lambda v: _name(v) if v else None),
        "policy": Field(str, max_len=128),
        "task": Field(str, max_len=1024),
        "users": Field(list, check=_users),
        "episodes": Field(int, check=in_range(1, 100_000)),
        "expires_s": Field(float, required=False, default=24 * 3600.0, check=in_range(1, 365 * 24 * 3600)),
        "lease_s": Field(float, required=False, default=DEFAULT_LEASE_S, check=in_range(0.1, 24 * 3600)),
    }),
    # drain: no new claims, but the active ones may still upload (a policy's request replaced by its successor's)
    "request.cancel": CommandSpec({"request_id": Field(str, max_len=64),
                                   "drain": Field(bool, required=False, default=False)}),
    "request.list": CommandSpec({"status": Field(str, required=False, default="",
                                                 check=lambda v: one_of("", "open", "closed", "cancelled",
                                                                        "expired")(v))}),
    "stats": CommandSpec({"user": Field(str, required=False, default="", max_len=64)}),
    "status": CommandSpec(_EMPTY),
    "episodes": CommandSpec({"user": Field(str, required=False, default="", max_len=64)}),
}
USER_COMMANDS: dict[str, CommandSpec] = {
    "requests": CommandSpec(_EMPTY),
    "claim": CommandSpec({"request_id": Field(str, max_len=64), "robot": Field(str, check=_name)}),
    "renew": CommandSpec({"claim_id": Field(str, max_len=160)}),
    "release": CommandSpec({"claim_id": Field(str, max_len=160)}),
    # The shell's prepare step stores the recording and replaces it by {sha, size, meta, rejection}.
    "upload": CommandSpec({"claim_id": Field(str, max_len=160), "recording": Field(bytes)},
                          max_bytes=MAX_UPLOAD_BYTES, bulk_field="recording"),
    "episodes": CommandSpec(_EMPTY),
    "stats": CommandSpec(_EMPTY),
}

class Gateway:
    """The Domain the shell runs (bus.domain.Domain)."""

    stream = STREAM
    secret_fields = SECRET_FIELDS

    def __init__(self, max_upload_bytes: int = MAX_UPLOAD_BYTES,
                 prepare: dict[str, Callable[[Command], Command]] | None = None):
        """prepare: the shell's I/O step per command name (see CommandSpec.prepare)."""
        prepare = prepare or {}
        self.service_commands = {n: replace(c, prepare=prepare.get(n)) for n, c in SERVICE_COMMANDS.items()}
        self.user_commands = {n: replace(c, prepare=prepare.get(n)) for n, c in USER_COMMANDS.items()}
        self.user_commands["upload"] = replace(self.user_commands["upload"], max_bytes=max_upload_bytes)

    def initial(self) -> GatewayState:
        return GatewayState()

    apply = staticmethod(apply)
    decide = staticmethod(decide)
    answer = staticmethod(answer)
