"""The gateway's functional core: its state, the fold over its events, and its command handlers.

Does what the paper's Firebase did: users (Auth), recording requests with exclusive claims
(Firestore + real-time listeners), episode ingest and its checks (Cloud Functions), stats per worker.
No I/O here: the shell stores blobs, hashes passwords and reads the clock before `decide`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from bus.domain import (
    Answer,
    Command,
    CommandSpec,
    Decision,
    Draft,
    ServiceDomain,
    Tick,
    causation,
    commands,
    dispatch,
)
from bus.envelope import Event
from bus.errors import FleetError
from contracts.event import Fact
from contracts.gateway import (
    ALL_USERS,
    EPISODE_FACTS,
    GATEWAY,
    SECRET_FIELDS,
    USER_FACTS,
    AddUser,
    CancelRequest,
    ChangePassword,
    ClaimExpired,
    ClaimReleased,
    ClaimRenewed,
    ClaimRequest,
    CreateRequest,
    DisableUser,
    EnableUser,
    EpisodeAccepted,
    EpisodeRejected,
    GetStats,
    GetStatus,
    ListEpisodes,
    ListRequests,
    ListUsers,
    MyEpisodes,
    MyStats,
    NamedClaim,
    NamedUser,
    NewPassword,
    OpenRequests,
    PasswordChanged,
    ReleaseClaim,
    RenewClaim,
    RequestCancelled,
    RequestClaimed,
    RequestCreated,
    RequestExpired,
    Upload,
    UploadRecording,
    UserAdded,
    UserDisabled,
    UserEnabled,
    UserFilter,
)

STREAM = GATEWAY.name
# A recording on a lapsed claim is still taken this long after its lease's end; after it the claim
# is forgotten (and the upload refused as `no_claim`), so that the state does not keep every claim
# of every robot that never came back.
LAPSED_KEEP_S = 7 * 24 * 3600.0
MAX_UPLOAD_BYTES = 64 << 20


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

def _user_added(s: GatewayState, f: UserAdded, ev: Event) -> None:
    s.users[f.name] = User(f.name, f.salt, f.password_hash, f.bus_key, ev.time_ns)
    s.stats.setdefault(f.name, WorkerStats())


def _user_disabled(s: GatewayState, f: UserDisabled | UserEnabled, ev: Event) -> None:
    s.users[f.name].disabled = isinstance(f, UserDisabled)


def _password_changed(s: GatewayState, f: PasswordChanged, ev: Event) -> None:
    u = s.users[f.name]
    u.salt, u.password_hash, u.bus_key = f.salt, f.password_hash, f.bus_key


def _request_created(s: GatewayState, f: RequestCreated, ev: Event) -> None:
    s.requests[f.request_id] = Request(f.request_id, f.policy, f.task, list(f.users), f.episodes, f.lease_s,
                                       ev.time_ns, f.expires_ns)


def _request_ended(s: GatewayState, f: RequestCancelled | RequestExpired, ev: Event) -> None:
    req = s.requests[f.request_id]
    req.status = "cancelled" if isinstance(f, RequestCancelled) else "expired"
    if not (isinstance(f, RequestCancelled) and f.drain):  # a drained request keeps its claims until they
        _drop_claims(s, req, ev.time_ns)                   # upload, release or expire


def _claimed(s: GatewayState, f: RequestClaimed, ev: Event) -> None:
    c = Claim(f.claim_id, f.request_id, f.user, f.robot, ev.time_ns, f.lease_until_ns)
    s.requests[c.request_id].claims[c.claim_id] = c
    s.claims[c.claim_id] = c.request_id


def _renewed(s: GatewayState, f: ClaimRenewed, ev: Event) -> None:
    s.requests[s.claims[f.claim_id]].claims[f.claim_id].lease_until_ns = f.lease_until_ns


def _released(s: GatewayState, f: ClaimReleased, ev: Event) -> None:
    _release(s, f.claim_id)


def _claim_expired(s: GatewayState, f: ClaimExpired, ev: Event) -> None:
    _lapse(s, s.requests[f.request_id], f.claim_id, ev.time_ns)


def _episode(s: GatewayState, f: Upload, ev: Event) -> None:
    accepted = isinstance(f, EpisodeAccepted)
    ep = Episode(f.sha, f.user, f.robot, f.request_id, f.claim_id, accepted, f.reason, f.mode, f.policy_version,
                 f.stop_reason, f.duration_s, f.steps, f.size, ev.time_ns)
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


apply = dispatch({
    UserAdded: _user_added, UserDisabled: _user_disabled, UserEnabled: _user_disabled,
    PasswordChanged: _password_changed, RequestCreated: _request_created, RequestCancelled: _request_ended,
    RequestExpired: _request_ended, RequestClaimed: _claimed, ClaimRenewed: _renewed, ClaimReleased: _released,
    ClaimExpired: _claim_expired, EpisodeAccepted: _episode, EpisodeRejected: _episode,
})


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


def _user_answer(s: GatewayState, f: UserAdded | UserDisabled | UserEnabled | PasswordChanged) -> Any:
    return {"name": f.name, "event": f.TYPE}


def _request_answer(s: GatewayState, f: RequestCreated | RequestCancelled | RequestExpired) -> Any:
    return s.requests[f.request_id].summary()


def _lease_answer(s: GatewayState, f: RequestClaimed | ClaimRenewed) -> Any:
    request_id = f.request_id if isinstance(f, RequestClaimed) else None
    return {"claim_id": f.claim_id, "request_id": s.claims.get(f.claim_id, request_id),
            "lease_until_ns": f.lease_until_ns}


def _claim_answer(s: GatewayState, f: ClaimReleased | ClaimExpired) -> Any:
    return {"claim_id": f.claim_id, "event": f.TYPE}


def _upload_answer(s: GatewayState, f: Upload) -> Any:
    return episode_answer(s.episodes[f.sha], s)


_ANSWERS: Mapping[type[Fact], Callable[[GatewayState, Any], Any]] = {
    **dict.fromkeys(USER_FACTS, _user_answer), **dict.fromkeys((RequestCreated, RequestCancelled, RequestExpired),
                                                               _request_answer),
    RequestClaimed: _lease_answer, ClaimRenewed: _lease_answer, ClaimReleased: _claim_answer,
    ClaimExpired: _claim_answer, **dict.fromkeys(EPISODE_FACTS, _upload_answer),
}


def answer(s: GatewayState, f: Fact, ev: Event) -> Any:
    return _ANSWERS[type(f)](s, f)


def episode_answer(ep: Episode, s: GatewayState) -> dict[str, Any]:
    return {"sha": ep.sha, "accepted": ep.accepted, "reason": ep.reason, "request_id": ep.request_id,
            "request_status": s.requests[ep.request_id].status}


# ---- commands ----------------------------------------------------------------------------------

def _refuse(code: str, message: str) -> FleetError:
    return FleetError(code, message)


def decide(s: GatewayState, cmd: Command[Any]) -> Decision:
    handler = _HANDLERS.get(cmd.name)
    if handler is None:
        raise _refuse("unknown_command", f"the gateway has no command {cmd.name!r}")
    return handler(s, cmd)


def _user_add(s: GatewayState, c: Command[AddUser]) -> Decision:
    b = c.body
    if b.name in s.users:
        raise _refuse("exists", f"user {b.name!r} exists; pick another name")
    return [Draft.of(UserAdded(b.name, b.salt, b.password_hash, b.bus_key))]


def _known_user(s: GatewayState, c: Command[NamedUser] | Command[NewPassword]) -> User:
    u = s.users.get(c.body.name)
    if u is None:
        raise _refuse("not_found", f"no user {c.body.name!r}; `fleet users list` shows them")
    return u


def _user_disable(s: GatewayState, c: Command[DisableUser]) -> Decision:
    u = _known_user(s, c)
    if u.disabled:
        return Answer({"name": u.name, "event": UserDisabled.TYPE})
    return [Draft.of(UserDisabled(u.name))]


def _user_enable(s: GatewayState, c: Command[EnableUser]) -> Decision:
    u = _known_user(s, c)
    if not u.disabled:
        return Answer({"name": u.name, "event": UserEnabled.TYPE})
    return [Draft.of(UserEnabled(u.name))]


def _user_password(s: GatewayState, c: Command[ChangePassword]) -> Decision:
    u = _known_user(s, c)
    b = c.body
    return [Draft.of(PasswordChanged(u.name, b.salt, b.password_hash, b.bus_key))]


def _user_list(s: GatewayState, c: Command[ListUsers]) -> Decision:
    return Answer([{"name": u.name, "disabled": u.disabled, "created_ns": u.created_ns,
                    **asdict(s.stats.get(u.name, WorkerStats()))} for u in s.users.values()])


def _request_create(s: GatewayState, c: Command[CreateRequest]) -> Decision:
    b = c.body
    rid = b.request_id or c.command_id
    if rid in s.requests:
        raise _refuse("exists", f"request {rid!r} exists; use another request_id")
    unknown = [u for u in b.users if u != ALL_USERS and u not in s.users]
    if unknown:
        raise FleetError("invalid", "the request names unknown users; add them first",
                         {"users": f"unknown: {unknown[:5]}"})
    return [Draft.of(RequestCreated(rid, b.policy, b.task, b.users, b.episodes, b.lease_s,
                                    c.now_ns + int(b.expires_s * 1e9)))]


def _request_cancel(s: GatewayState, c: Command[CancelRequest]) -> Decision:
    req = _open_request(s, c.body.request_id)
    return [Draft.of(RequestCancelled(req.request_id, drain=c.body.drain))]


def _request_list(s: GatewayState, c: Command[ListRequests]) -> Decision:
    status = c.body.status
    return Answer([r.summary() for r in s.requests.values() if status in ("", r.status)])


def _open_request(s: GatewayState, rid: str) -> Request:
    req = s.requests.get(rid)
    if req is None:
        raise _refuse("not_found", f"no request {rid!r}")
    if req.status != "open":
        raise _refuse("closed", f"request {rid!r} is {req.status}")
    return req


def _whose(c: Command[UserFilter] | Command[MyStats] | Command[MyEpisodes]) -> str:
    """Whose to answer: a worker sees only their own (their command names no user); the admin the
    user the body names, or everyone's ("")."""
    if c.user:
        return c.user
    assert isinstance(c.body, UserFilter)
    return c.body.user


def _stats(s: GatewayState, c: Command[GetStats] | Command[MyStats]) -> Decision:
    user = _whose(c)
    return Answer({u: asdict(st) for u, st in s.stats.items() if user in ("", u)})


def _status(s: GatewayState, c: Command[GetStatus]) -> Decision:
    reqs = list(s.requests.values())
    return Answer({
        "users": len(s.users),
        "requests_open": sum(r.status == "open" for r in reqs),
        "requests_closed": sum(r.status == "closed" for r in reqs),
        "claims_active": len(s.claims),
        "episodes_accepted": sum(e.accepted for e in s.episodes.values()),
        "episodes_rejected": sum(not e.accepted for e in s.episodes.values()),
    })


def _episode_list(s: GatewayState, c: Command[ListEpisodes] | Command[MyEpisodes]) -> Decision:
    user = _whose(c)
    return Answer([asdict(e) for e in s.episodes.values() if user in ("", e.user)])


def _requests_for_user(s: GatewayState, c: Command[OpenRequests]) -> Decision:
    assert c.user
    return Answer([r.summary() for r in s.requests.values() if r.permits(c.user) and r.free() > 0])


def _active_user(s: GatewayState, c: Command[Any]) -> User:
    u = s.users.get(c.user or "")
    if u is None or u.disabled:
        raise _refuse("forbidden", f"user {c.user!r} is unknown or disabled")
    return u


def _claim(s: GatewayState, c: Command[ClaimRequest]) -> Decision:
    _active_user(s, c)
    req = _open_request(s, c.body.request_id)
    if not req.permits(c.user or ""):
        raise _refuse("forbidden", f"request {req.request_id!r} is not for user {c.user!r}")
    if req.free() <= 0:
        raise _refuse("taken", f"request {req.request_id!r} has no free episode; another worker claimed it")
    return [Draft.of(RequestClaimed(causation(c), req.request_id, c.user or "", c.body.robot,
                                    c.now_ns + int(req.lease_s * 1e9)))]


def _own_claim(s: GatewayState, c: Command[NamedClaim]) -> Claim:
    claim_id = c.body.claim_id
    rid = s.claims.get(claim_id)
    claim = s.requests[rid].claims[claim_id] if rid else None
    if claim is None or claim.user != c.user:
        raise _refuse("no_claim", f"claim {claim_id!r} is not an active claim of {c.user!r}; "
                      f"it was released, lapsed over {LAPSED_KEEP_S / 86400:g} days ago, or was never yours: "
                      "claim the request again")
    return claim


def _renew(s: GatewayState, c: Command[RenewClaim]) -> Decision:
    claim = _own_claim(s, c)
    lease = s.requests[claim.request_id].lease_s
    return [Draft.of(ClaimRenewed(claim.claim_id, c.now_ns + int(lease * 1e9)))]


def _release_cmd(s: GatewayState, c: Command[ReleaseClaim]) -> Decision:
    claim = _own_claim(s, c)
    return [Draft.of(ClaimReleased(claim.claim_id, claim.request_id))]


def _upload(s: GatewayState, c: Command[UploadRecording]) -> Decision:
    """Decides on a recording the shell has stored and inspected (its prepared fields, `prepare_upload`)."""
    b = c.body
    meta = b.meta
    assert meta is not None, "upload needs its prepare step (the shell's prepare_upload)"
    known = s.episodes.get(b.sha)
    if known is not None and known.user == c.user:
        return Answer({**episode_answer(known, s), "duplicate": True})
    _active_user(s, c)
    lapsed = s.lapsed.get(b.claim_id)
    claim = lapsed if lapsed is not None and lapsed.user == c.user else _own_claim(s, c)
    if known is not None:
        raise _refuse("duplicate", "another worker uploaded this very recording; record your own episode")
    reason = b.rejection
    if not reason and meta.user != c.user:
        reason = f"the recording names user {meta.user!r}, not the uploader {c.user!r}"
    if not reason and meta.claim_id != claim.claim_id:
        reason = f"the recording is for claim {meta.claim_id!r}, not {claim.claim_id!r}"
    req = s.requests[claim.request_id]
    if not reason and req.policy != "teleop" and meta.policy_version != req.policy:
        reason = f"the request asks for policy {req.policy!r}, the recording ran {meta.policy_version!r}"
    if not reason and claim is lapsed and req.free() <= 0:
        # Kept (it is stored), not counted: the request went on without this claim.
        reason = (f"late: claim {claim.claim_id!r} had lapsed (its lease ran out, or the request ended) and request "
                  f"{req.request_id!r} ({req.status}) has no free episode left for it")
    upload = EpisodeRejected if reason else EpisodeAccepted
    return [Draft.of(upload(
        b.sha, c.user or "", claim.robot, claim.request_id, claim.claim_id, reason, meta.mode,
        meta.policy_version, meta.stop_reason, (meta.ended_ns - meta.started_ns) / 1e9, meta.steps, b.size))]


def _tick(s: GatewayState, c: Command[Tick]) -> Decision:
    drafts: list[Draft] = []
    for req in s.requests.values():
        if req.status == "open" and req.expires_ns <= c.now_ns:
            drafts.append(Draft.of(RequestExpired(req.request_id)))
            continue
        drafts += [Draft.of(ClaimExpired(cl.claim_id, req.request_id))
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

SERVICE_COMMANDS: dict[str, CommandSpec] = commands(
    AddUser, ChangePassword, DisableUser, EnableUser, ListUsers, CreateRequest, CancelRequest, ListRequests,
    GetStats, GetStatus, ListEpisodes)
USER_COMMANDS: dict[str, CommandSpec] = commands(
    OpenRequests, ClaimRequest, RenewClaim, ReleaseClaim,
    CommandSpec(UploadRecording, max_bytes=MAX_UPLOAD_BYTES, bulk_field="recording"), MyEpisodes, MyStats)

DOMAIN = ServiceDomain(STREAM, GatewayState, GATEWAY.decode, apply, decide, answer, SERVICE_COMMANDS,
                       USER_COMMANDS, SECRET_FIELDS)


def gateway_domain(max_upload_bytes: int = MAX_UPLOAD_BYTES,
           prepare: Mapping[str, Callable[[Command[Any]], Command[Any]]] | None = None) -> ServiceDomain[GatewayState]:
    """The Domain the shell runs: with its I/O step per command name (see CommandSpec.prepare), and
    its limit on uploads."""
    d = DOMAIN.prepared(prepare or {})
    upload = replace(d.user_commands["upload"], max_bytes=max_upload_bytes)
    return replace(d, user_commands={**d.user_commands, "upload": upload})
