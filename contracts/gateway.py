"""The gateway's stream (`gateway`): users, recording requests and their claims, uploaded episodes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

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
