"""Key expressions of the bus (ARCHITECTURE.md, "The bus"). Build keys only through these helpers.

The prefix is `fleet` unless a deployment sets FLEET_PREFIX; every process of one deployment
must agree on it.
"""

from __future__ import annotations

import os
import re

# The site's own bus users, one per service process (and the operator's `admin`); workers are the rest.
SERVICES = ("router", "admin", "gateway", "registry", "learner", "labeler", "robots", "dashboard")
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")


def prefix() -> str:
    return os.environ.get("FLEET_PREFIX", "fleet")


def check_name(name: str, what: str = "name") -> str:
    """A key segment that names a user, stream, service or robot: no wildcards, no slashes."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ValueError(
            f"{what} {name!r} is not valid: use 1-64 of a-z 0-9 _ . - starting with a letter or digit"
        )
    return name


def event(stream: str, type_: str, root: str | None = None) -> str:
    """An event's key; `root` in place of the prefix for events replayed under a prefix of their own."""
    return f"{root or prefix()}/ev/{stream}/{type_}"


def events_of(stream: str = "*", root: str | None = None) -> str:
    return f"{root or prefix()}/ev/{stream}/*"


def replay_root() -> str:
    """Where `fleet replay publish` puts logged events by default: inside the site's ACL, apart from the
    live streams (each has exactly one writer)."""
    return f"{prefix()}/replay"


def journal(stream: str) -> str:
    return f"{prefix()}/journal/{stream}"


def journal_after(stream: str, seq: int) -> str:
    """The stream's journal query for the events after `seq` (a page of them, and `last_seq`)."""
    return f"{journal(stream)}?after={seq}"


def command(service: str, name: str) -> str:
    return f"{prefix()}/cmd/{service}/{name}"


def commands_of(service: str) -> str:
    """Every command of one service: the key expression its queryable serves."""
    return command(service, "*")


def user_commands() -> str:
    """Every worker's commands: the gateway's queryable (the router authenticated each `<user>`)."""
    return user("*", "cmd", "*")


def user(name: str, *rest: str) -> str:
    return "/".join([prefix(), "user", name, *rest])


def user_command(name: str, command_name: str) -> str:
    return user(name, "cmd", command_name)


def user_notify(name: str, kind: str) -> str:
    return user(name, "notify", kind)


def probe(name: str) -> str:
    """Served by nobody: the router's prompt "no one has it" shows a session still heard (bus.watchdog)."""
    return f"{prefix()}/probe/{name}"


def blob(sha256: str) -> str:
    return f"{prefix()}/blob/{sha256}"


def live(kind: str, ident: str = "**") -> str:
    return f"{prefix()}/live/{kind}/{ident}"


def live_all() -> str:
    """Every liveliness token: services' and robots'."""
    return f"{prefix()}/live/**"


def live_of(key: str) -> tuple[str, str] | None:
    """(kind, ident) of a liveliness token's key (`service`, `gateway`; `robot`, `alice/r1`); None for
    a key outside `<prefix>/live/`."""
    root = f"{prefix()}/live/"
    if not key.startswith(root):
        return None
    kind, _, ident = key[len(root):].partition("/")
    return kind, ident


def public(*rest: str) -> str:
    """The public policy keys: every authenticated user may read them."""
    return "/".join([prefix(), "policy", *rest])


def user_of(key: str) -> str | None:
    """The `<user>` segment of a key under `fleet/user/<user>/...` (authenticated by the router's ACL)."""
    parts = key.split("/")
    p = prefix().split("/")
    n = len(p)
    if parts[:n] == p and len(parts) > n + 1 and parts[n] == "user":
        return parts[n + 1]
    return None
