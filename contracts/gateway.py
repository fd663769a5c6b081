"""The gateway's stream (`gateway`): users, recording requests and their claims, uploaded episodes;
and its commands (the admin's, `<prefix>/cmd/gateway/...`, and the workers', `<prefix>/user/<u>/cmd/...`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from bus.keys import NAME_RE
from bus.recording import EpisodeMeta
from bus.schema import CommandBody, in_range, one_of, param, prepared
from contracts.event import Fact, Stream

# Kept in the journal, never published or shown (bus.service.redact_fields): so a reader other than
# the gateway gets user.added and user.password_changed without them, and they default to "".
SECRET_FIELDS = ("salt", "password_hash", "bus_key")


@dataclass(frozen=True, slots=True)
class Credentials(Fact):
    """A user's password as the gateway keeps it: a salted scrypt hash, and the bus key."""

    name: str
    salt: str = ""
    password_hash: str = ""
    bus_key: str = ""  # what the router checks (bus.session.bus_key)


@dataclass(frozen=True, slots=True)
class UserAdded(Credentials):
    TYPE: ClassVar[str] = "user.added"


@dataclass(frozen=True, slots=True)
class PasswordChanged(Credentials):
    TYPE: ClassVar[str] = "user.password_changed"


@dataclass(frozen=True, slots=True)
class UserSwitched(Fact):
    name: str


@dataclass(frozen=True, slots=True)
class UserDisabled(UserSwitched):
    TYPE: ClassVar[str] = "user.disabled"


@dataclass(frozen=True, slots=True)
class UserEnabled(UserSwitched):
    TYPE: ClassVar[str] = "user.enabled"


@dataclass(frozen=True, slots=True)
class RequestCreated(Fact):
    TYPE: ClassVar[str] = "request.created"
    request_id: str
    policy: str  # "teleop", or the policy version the robots run
    task: str
    users: list[str]  # names, or ["*"] for every user
    episodes: int
    lease_s: float
    expires_ns: int


@dataclass(frozen=True, slots=True)
class RequestCancelled(Fact):
    TYPE: ClassVar[str] = "request.cancelled"
    SPARSE: ClassVar[frozenset[str]] = frozenset({"drain"})
    request_id: str
    drain: bool = False  # no new claims, the active ones may still upload


@dataclass(frozen=True, slots=True)
class RequestExpired(Fact):
    TYPE: ClassVar[str] = "request.expired"
    request_id: str


@dataclass(frozen=True, slots=True)
class RequestClaimed(Fact):
    TYPE: ClassVar[str] = "request.claimed"
    claim_id: str  # the claim command's causation, `<user>/<command_id>`
    request_id: str
    user: str
    robot: str
    lease_until_ns: int


@dataclass(frozen=True, slots=True)
class ClaimRenewed(Fact):
    TYPE: ClassVar[str] = "claim.renewed"
    claim_id: str
    lease_until_ns: int


@dataclass(frozen=True, slots=True)
class ClaimEnded(Fact):
    """A claim that ended without an upload."""

    claim_id: str
    request_id: str


@dataclass(frozen=True, slots=True)
class ClaimReleased(ClaimEnded):
    TYPE: ClassVar[str] = "claim.released"


@dataclass(frozen=True, slots=True)
class ClaimExpired(ClaimEnded):
    TYPE: ClassVar[str] = "claim.expired"


@dataclass(frozen=True, slots=True)
class Upload(Fact):
    """An uploaded recording, stored as blob `sha`, and what the gateway made of it."""

    sha: str
    user: str
    robot: str
    request_id: str
    claim_id: str
    reason: str  # why rejected; "" when accepted
    mode: str  # teleop | policy
    policy_version: str
    stop_reason: str
    duration_s: float
    steps: int
    size: int


@dataclass(frozen=True, slots=True)
class EpisodeAccepted(Upload):
    TYPE: ClassVar[str] = "episode.accepted"


@dataclass(frozen=True, slots=True)
class EpisodeRejected(Upload):
    TYPE: ClassVar[str] = "episode.rejected"


USER_FACTS = (UserAdded, UserDisabled, UserEnabled, PasswordChanged)
EPISODE_FACTS = (EpisodeAccepted, EpisodeRejected)
# those that name a request (`request_id`), each changing its status or its free episodes
REQUEST_FACTS = (RequestCreated, RequestCancelled, RequestExpired, RequestClaimed, ClaimReleased, ClaimExpired, Upload)
GATEWAY = Stream("gateway", "gateway", (
    *USER_FACTS, RequestCreated, RequestCancelled, RequestExpired, RequestClaimed, ClaimRenewed, ClaimReleased,
    ClaimExpired, *EPISODE_FACTS), doc="users, recording requests and their claims, uploaded episodes")


# ---- commands ----------------------------------------------------------------------------------

ALL_USERS = "*"
DEFAULT_LEASE_S = 120.0
REQUEST_STATUSES = ("open", "closed", "cancelled", "expired")


def name_check(v: str) -> str | None:
    return None if NAME_RE.match(v) else "must be 1-64 of a-z 0-9 _ . - starting with a letter or digit"


def _users(v: list) -> str | None:
    bad = [u for u in v if not isinstance(u, str) or (u != ALL_USERS and not NAME_RE.match(u))]
    if not v:
        return "name at least one user, or '*'"
    return f"not user names: {bad[:5]}" if bad else None


def _password(v: str) -> str | None:
    return None if len(v) >= 8 else "must have at least 8 characters"


@dataclass(frozen=True, slots=True, kw_only=True)
class NewPassword(CommandBody):
    """A user's name and password; the shell's prepare step turns the password into a fresh salt,
    its hash and the bus key (and drops it), so that decide never sees it."""

    name: str = param(check=name_check)
    password: str = param(max_len=256, check=_password)
    salt: str = prepared("")
    password_hash: str = prepared("")
    bus_key: str = prepared("")


@dataclass(frozen=True, slots=True, kw_only=True)
class AddUser(NewPassword):
    NAME: ClassVar[str] = "user.add"


@dataclass(frozen=True, slots=True, kw_only=True)
class ChangePassword(NewPassword):
    NAME: ClassVar[str] = "user.password"


@dataclass(frozen=True, slots=True, kw_only=True)
class NamedUser(CommandBody):
    name: str = param(check=name_check)


@dataclass(frozen=True, slots=True, kw_only=True)
class DisableUser(NamedUser):
    NAME: ClassVar[str] = "user.disable"


@dataclass(frozen=True, slots=True, kw_only=True)
class EnableUser(NamedUser):
    NAME: ClassVar[str] = "user.enable"


@dataclass(frozen=True, slots=True, kw_only=True)
class ListUsers(CommandBody):
    NAME: ClassVar[str] = "user.list"


@dataclass(frozen=True, slots=True, kw_only=True)
class CreateRequest(CommandBody):
    NAME: ClassVar[str] = "request.create"
    request_id: str = param("", check=lambda v: name_check(v) if v else None)  # "": the command id
    policy: str = param(max_len=128)  # "teleop", or the policy version the robots run
    task: str = param(max_len=1024)
    users: list[str] = param(check=_users)  # names, or ["*"] for every user
    episodes: int = param(check=in_range(1, 100_000))
    expires_s: float = param(24 * 3600.0, check=in_range(1, 365 * 24 * 3600))
    lease_s: float = param(DEFAULT_LEASE_S, check=in_range(0.1, 24 * 3600))


@dataclass(frozen=True, slots=True, kw_only=True)
class CancelRequest(CommandBody):
    NAME: ClassVar[str] = "request.cancel"
    request_id: str = param(max_len=64)
    # no new claims, but the active ones may still upload (a policy's request replaced by its successor's)
    drain: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class ListRequests(CommandBody):
    NAME: ClassVar[str] = "request.list"
    status: str = param("", check=one_of("", *REQUEST_STATUSES))  # "": every status


@dataclass(frozen=True, slots=True, kw_only=True)
class UserFilter(CommandBody):
    user: str = param("", max_len=64)  # "": every user's


@dataclass(frozen=True, slots=True, kw_only=True)
class GetStats(UserFilter):
    NAME: ClassVar[str] = "stats"


@dataclass(frozen=True, slots=True, kw_only=True)
class ListEpisodes(UserFilter):
    NAME: ClassVar[str] = "episodes"


@dataclass(frozen=True, slots=True, kw_only=True)
class GetStatus(CommandBody):
    NAME: ClassVar[str] = "status"


# the workers' commands: each acts for the user its key names (Command.user)

@dataclass(frozen=True, slots=True, kw_only=True)
class OpenRequests(CommandBody):
    """The open requests with free episodes that the worker may claim."""

    NAME: ClassVar[str] = "requests"


@dataclass(frozen=True, slots=True, kw_only=True)
class ClaimRequest(CommandBody):
    NAME: ClassVar[str] = "claim"
    request_id: str = param(max_len=64)
    robot: str = param(check=name_check)


@dataclass(frozen=True, slots=True, kw_only=True)
class NamedClaim(CommandBody):
    claim_id: str = param(max_len=160)  # `<user>/<command_id>`


@dataclass(frozen=True, slots=True, kw_only=True)
class RenewClaim(NamedClaim):
    NAME: ClassVar[str] = "renew"


@dataclass(frozen=True, slots=True, kw_only=True)
class ReleaseClaim(NamedClaim):
    NAME: ClassVar[str] = "release"


@dataclass(frozen=True, slots=True, kw_only=True)
class UploadRecording(NamedClaim):
    """A recording (the bulk payload) for a claim; the shell's prepare step stores and inspects it,
    setting what decide reads (and dropping the bytes, which the blob store has then)."""

    NAME: ClassVar[str] = "upload"
    recording: bytes
    sha: str = prepared("")
    size: int = prepared(0)
    meta: EpisodeMeta | None = prepared(None)  # the recording's own facts
    rejection: str = prepared("")  # why the app's rules refuse it; "" when acceptable


@dataclass(frozen=True, slots=True, kw_only=True)
class MyEpisodes(CommandBody):
    NAME: ClassVar[str] = "episodes"


@dataclass(frozen=True, slots=True, kw_only=True)
class MyStats(CommandBody):
    NAME: ClassVar[str] = "stats"
