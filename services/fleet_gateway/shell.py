"""The gateway process: the Gateway domain on the bus, with its blob store and the router's user file."""

from __future__ import annotations

import argparse
import hashlib
import json
import secrets
from dataclasses import replace
from typing import Any

import zenoh

from bus import keys
from bus.blobs import BlobStore, sha256
from bus.domain import Command, Notice
from bus.envelope import Event
from bus.errors import FleetError
from bus.journal import Journal
from bus.recording import inspect
from bus.runner import service_main
from bus.service import ServiceShell, reply_error
from bus.session import bus_key
from bus.site import Site, write_private
from contracts.gateway import GATEWAY, REQUEST_FACTS, USER_FACTS, NewPassword, Upload, UploadRecording
from services.fleet_gateway.domain import MAX_UPLOAD_BYTES, GatewayState, gateway_domain

NAME = "gateway"
USER_TYPES = frozenset(f.TYPE for f in USER_FACTS)  # the events that change the router's users file


def password_hash(password: str, salt: str) -> str:
    return hashlib.scrypt(password.encode(), salt=bytes.fromhex(salt), n=2**14, r=8, p=1, dklen=32).hex()


def notices(s: GatewayState, ev: Event) -> list[Notice]:
    """Real-time notifications that follow the gateway's events (the paper's real-time listeners):
    the uploader hears of their episode; every permitted worker hears of a request whose free count
    or status changed."""
    f = GATEWAY.decode(ev)
    out: list[Notice] = []
    if isinstance(f, Upload):
        out.append(Notice(keys.user_notify(f.user, "episode"), {"event": ev.type, **ev.body}))
    if isinstance(f, REQUEST_FACTS) and f.request_id in s.requests:
        out += _request_notices(s, s.requests[f.request_id])
    return out


def _request_notices(s: GatewayState, req: Any) -> list[Notice]:
    summary = req.summary()
    return [Notice(keys.user_notify(u, "request"), summary) for u in s.permitted_users(req)]


class GatewayShell(ServiceShell):
    def __init__(self, site: Site, session: zenoh.Session, max_upload_bytes: int = MAX_UPLOAD_BYTES):
        self.site = site
        self.blobs = BlobStore(site.service_dir(NAME) / "blobs")
        domain = gateway_domain(max_upload_bytes, prepare={"user.add": self.prepare_user_add,
                                                           "user.password": self.prepare_user_add,
                                                           "upload": self.prepare_upload})
        super().__init__(NAME, domain, session, Journal.open(site.service_dir(NAME) / "journal", domain.stream),
                         tick_s=0.5, notices=notices, on_events=self.after_events)
        self.write_router_users()

    def start(self) -> None:
        super().start()
        self.serve(keys.user("*", "recording", "*"), "recording", self.serve_recording)
        self.serve_blobs(self.blobs)

    # -- I/O steps before decide --
    def prepare_user_add(self, cmd: Command[NewPassword]) -> Command[NewPassword]:
        """user.add and user.password: the password becomes a fresh salt, its hash and the bus key."""
        salt = secrets.token_hex(16)
        name, password = cmd.body.name, cmd.body.password
        return replace(cmd, body=replace(cmd.body, password="", salt=salt, password_hash=password_hash(password, salt),
                                         bus_key=bus_key(self.site.site_id, name, password)))

    def prepare_upload(self, cmd: Command[UploadRecording]) -> Command[UploadRecording]:
        data = cmd.body.recording
        sha = sha256(data)
        insp = inspect(data)
        self.blobs.put(data, sha)  # durable before the event that names it
        return replace(cmd, body=replace(cmd.body, recording=b"", sha=sha, size=len(data), meta=insp.meta,
                                         rejection=insp.rejection or ""))

    # -- extra queryables --
    def serve_recording(self, q: zenoh.Query, s: GatewayState) -> None:
        key = str(q.key_expr)
        user, sha = keys.user_of(key), key.rsplit("/", 1)[-1]
        ep = s.episodes.get(sha)
        if ep is None or ep.user != user:
            reply_error(q, FleetError("not_found", f"user {user!r} has no recording {sha}"))
            return
        q.reply(q.key_expr, self.blobs.get(sha))

    # -- after durable events --
    def after_events(self, s: GatewayState, events: list[Event]) -> None:
        if any(ev.type in USER_TYPES for ev in events):
            self.write_router_users()

    def write_router_users(self) -> None:
        """The router's view of the users: enabled users and their bus keys (it reloads on change)."""
        users = {u.name: u.bus_key for u in self.state.users.values() if not u.disabled}
        if users != self.site.user_keys():
            write_private(self.site.users_path, json.dumps(users, indent=2, sort_keys=True))


def main(argv: list[str] | None = None) -> int:
    def add_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--max-upload-mb", type=float, default=MAX_UPLOAD_BYTES / (1 << 20),
                       help="largest recording accepted, in MiB")

    def build(site: Site, session: zenoh.Session, args: argparse.Namespace) -> ServiceShell:
        return GatewayShell(site, session, int(args.max_upload_mb * (1 << 20)))

    return service_main(NAME, build, add_args, argv)

