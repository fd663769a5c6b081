"""Filing recordings as a worker's, through the site's own flow: the operator asks the worker for N
teleop episodes (`request.create`, as `fleet requests create` does), and the worker, logged in as
themselves (their bus key, as robots.real and robots.sim log in), claims one episode per recording
and uploads it on that claim; the gateway checks each (bus.recording.inspect) and answers.

Nothing is left half-done: an upload is the gateway's to accept or refuse whole; a claim whose upload
failed is released; and when the importer ends with episodes of its request unfilled (refused, or an
error), it cancels the request, so that no other robot is asked for them.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from bus import client
from bus.errors import FleetError
from bus.schema import CommandBody
from bus.session import BusConfig, bus_key
from bus.site import Site
from contracts.gateway import CancelRequest, ClaimRequest, CreateRequest, ListRequests, MyStats, ReleaseClaim

log = logging.getLogger(__name__)

LEASE_S = 600.0  # a claim holds while its recording is rebuilt and uploaded (60 s at most per try)
UPLOAD_RETRY_S = 120.0  # an unanswered upload is asked again with its command id: the gateway answers it once


def worker_config(data: Path, user: str, password: str, bus_config: Path | None = None) -> BusConfig:
    """The worker's session to the site in `data` (its site.json: the site id that salts the bus key,
    the router's endpoint), or through `bus_config`'s endpoints and TLS (`fleet certs robot`)."""
    site = Site(data)
    cfg = site.config()
    base = BusConfig.load(bus_config) if bus_config else BusConfig(endpoints=[str(cfg["endpoint"])])
    if base.tls is None and any(e.startswith("tls/") for e in base.endpoints):
        raise FleetError("bad_config", f"the site's router {', '.join(base.endpoints)} is TLS: give --bus-config with "
                         "the site CA and a certificate for the worker (see `fleet certs robot`)")
    return dataclasses.replace(base, user=user, password=bus_key(site.site_id, user, password))


@dataclass
class Filed:
    """The gateway's word on one recording."""

    name: str
    accepted: bool
    reason: str  # why it was refused; "" when accepted
    sha: str = ""


class RequestFiling:
    """One import's request and its uploads. `gateway(command, body)` is the operator's call (an admin
    session); `worker` the worker's own session."""

    def __init__(self, gateway: Callable[[str, dict[str, Any]], Any], worker: zenoh.Session, user: str, robot: str):
        self.gateway, self.worker, self.user, self.robot = gateway, worker, user, robot
        self.request_id = ""

    def check_login(self) -> None:
        """The worker's session is let in and the gateway answers them (a wrong password fails here,
        before any request exists)."""
        self._worker(MyStats())

    def open(self, task: str, episodes: int) -> str:
        req = self._admin(CreateRequest(policy="teleop", task=task, users=[self.user], episodes=episodes,
                                        lease_s=LEASE_S))
        self.request_id = str(req["request_id"])
        return self.request_id

    def file(self, name: str, build: Callable[[str, str], bytes]) -> Filed:
        """Claims one episode, builds the recording for it (`build(request_id, claim_id)`, which raises
        ValueError or OSError for a recording it cannot build), uploads it. A recording that cannot be
        built or that the gateway will not take is reported (Filed with the reason) and its claim
        released; anything else (Ctrl-C, the site gone) releases it and is raised."""
        claim = self._worker(ClaimRequest(request_id=self.request_id, robot=self.robot))
        claim_id = str(claim["claim_id"])
        try:
            try:
                recording = build(self.request_id, claim_id)
            except (ValueError, OSError) as e:  # the recording's own fault (a file gone or changed): skip it
                self._release(claim_id)
                return Filed(name, False, f"not converted: {e}")
            try:
                answer = client.upload(self.worker, self.user, claim_id, recording, timeout=60.0,
                                       retry_s=UPLOAD_RETRY_S)
            except FleetError as e:
                if e.code in ("unavailable", "internal"):
                    raise
                self._release(claim_id)  # too_large, not_a_recording, ...: the gateway will never take it
                return Filed(name, False, str(e))
        except BaseException:
            self._release(claim_id)
            raise
        return Filed(name, bool(answer["accepted"]), str(answer.get("reason") or ""), str(answer["sha"]))

    def close(self) -> str:
        """Cancels the request if it still asks for episodes (some were refused, or the import stopped);
        returns its status."""
        if not self.request_id:
            return ""
        mine = [r for r in self._admin(ListRequests()) if r["request_id"] == self.request_id]
        if mine and mine[0]["status"] == "open":
            return str(self._admin(CancelRequest(request_id=self.request_id))["status"])
        return str(mine[0]["status"]) if mine else ""

    def _admin(self, body: CommandBody) -> Any:
        return self.gateway(body.NAME, body.to_body())

    def _worker(self, body: CommandBody) -> Any:
        return client.as_user(self.worker, self.user, body.NAME, body.to_body(), timeout=5.0, retry_s=10.0)

    def _release(self, claim_id: str) -> None:
        try:
            self._worker(ReleaseClaim(claim_id=claim_id))
        except FleetError as e:  # its lease runs out on its own, and the request is cancelled at the end
            log.info("release of %s: %s", claim_id, e)
