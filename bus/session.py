"""Zenoh session set-up: client, peer or router; user/password; TLS as an option; a config file.

Every process opens its session through `open_session` after any fork, and closes it
(`close_session`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import socket
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from bus.errors import FleetError

log = logging.getLogger(__name__)


# Zenoh closes a link whose send queue stays blocked for 5 s (its default `wait_before_close`). On a
# slow link the kernel's socket buffers take megabytes at once and then let a writer on only as they
# drain by a third or so: behind 0.3 MB/s a 10 MB upload blocked that long and every try killed its
# own link (bench/slow_link.py). Uploads time out at 60 s, and a dead link goes at its lease anyway.
WAIT_BEFORE_CLOSE_US = 60_000_000


def tx_config() -> dict[str, Any]:
    """`transport.link.tx` of every session this project opens, router and clients alike."""
    return {"queue": {"congestion_control": {"block": {"wait_before_close": WAIT_BEFORE_CLOSE_US}}}}


@dataclass
class TlsConfig:
    """PEM files: the CA that signs the router (and, with mutual TLS, the robot certificates)."""

    root_ca: str
    cert: str | None = None  # this process's certificate (mutual TLS, or a router's listen cert)
    key: str | None = None


@dataclass
class BusConfig:
    endpoints: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    mode: str = "client"  # client | peer | router
    user: str | None = None
    password: str | None = None  # the bus key (see bus_key); never a user's plain password
    tls: TlsConfig | None = None
    listen: list[str] = field(default_factory=list)  # a peer's own endpoints (a router listens on `endpoints`)

    @classmethod
    def load(cls, path: Path | str) -> BusConfig:
        """Reads a JSON file {endpoints, mode, user, password, listen, tls: {root_ca, cert, key}}. TLS paths
        relative to the file are made absolute, and checked: Zenoh would report a missing certificate only
        as a session that never opens."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise FleetError("bad_config", f"cannot read bus config {path}: {e}") from e
        tls = d.pop("tls", None)
        try:
            cfg = cls(**d, tls=TlsConfig(**tls) if tls else None)
        except TypeError as e:
            raise FleetError("bad_config", f"bus config {path}: {e}; see docs/bus.md") from e
        if cfg.tls is not None:
            for name in ("root_ca", "cert", "key"):
                value = getattr(cfg.tls, name)
                if value is not None:
                    full = (path.parent / value).resolve()
                    if not full.is_file():
                        raise FleetError("bad_config", f"bus config {path}: tls.{name} {full} is not a file")
                    setattr(cfg.tls, name, str(full))
            if (cfg.tls.cert is None) != (cfg.tls.key is None):
                raise FleetError("bad_config", f"bus config {path}: tls needs both cert and key, or neither")
        return cfg

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self), indent=2))
        path.chmod(0o600)

    def zenoh_config(self, persistent: bool = False) -> dict[str, Any]:
        """persistent: a service or robot, which rides out router outages (see open_session);
        otherwise a command-line tool, whose opening fails within a few seconds without a router."""
        key = "listen" if self.mode == "router" else "connect"
        cfg: dict[str, Any] = {
            "mode": self.mode,
            key: {"endpoints": list(self.endpoints)},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": self.mode != "client"}},
        }
        if self.listen and self.mode == "peer":
            cfg["listen"] = {"endpoints": list(self.listen)}
        if self.mode != "router":
            cfg["connect"]["timeout_ms"] = 0 if persistent else 3000
            cfg["connect"]["exit_on_failure"] = not persistent
            # Reconnect fast after the router restarts (it does when the users change).
            cfg["connect"]["retry"] = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
        cfg["transport"] = {"link": {"tx": tx_config()}}
        if self.user is not None and self.mode != "router":
            cfg["transport"]["auth"] = {"usrpwd": {"user": self.user, "password": self.password or ""}}
        if self.tls is not None:
            tls: dict[str, Any] = {"root_ca_certificate": self.tls.root_ca}
            if self.tls.cert and self.tls.key:
                prefix = "listen" if self.mode == "router" else "connect"
                tls[f"{prefix}_certificate"] = self.tls.cert
                tls[f"{prefix}_private_key"] = self.tls.key
                tls["enable_mtls"] = True
            cfg["transport"]["link"]["tls"] = tls
        return cfg


def bus_key(site_id: str, user: str, password: str) -> str:
    """The secret a user presents to the router, derived from their password.

    The router's user/password check needs a secret it can compare, so its dictionary holds
    this derivation (scrypt, salted by site and user), never the password itself.
    """
    salt = hashlib.sha256(f"openbot-fleet/{site_id}/{user}".encode()).digest()
    return hashlib.scrypt(password.encode(), salt=salt, n=2**14, r=8, p=1, dklen=24).hex()


def open_session(cfg: BusConfig, persistent: bool = False, stop: threading.Event | None = None) -> zenoh.Session:
    """Opens a session. A command-line tool (persistent=False) fails within seconds without a
    router. A service or robot (persistent=True) waits for the router, retrying with backoff until
    it answers or `stop` is set (a Zenoh client cannot open without one); once open, the session
    rides out outages and reconnects by itself. A wrong password retries too: the router does not
    say why it refused, so the log line names both causes."""
    check_endpoints(cfg.endpoints + cfg.listen)  # a typo is not worth a retry
    delay = 0.1
    while True:
        try:
            return _open(cfg, persistent)
        except FleetError as e:
            if not persistent or (stop is not None and stop.is_set()):
                raise
            log.warning("%s; retrying in %.1f s", e, delay)
            if stop is not None and stop.wait(delay):
                raise
            if stop is None:
                time.sleep(delay)
            delay = min(2.0, delay * 2)


def close_session(session: zenoh.Session) -> None:
    """Closes a client session at the end of its work. On a loaded machine Zenoh's close can time
    out (`ZError: close operation timed out`); what was sent is sent by then, and the router drops
    the session at its lease, so that is logged, not raised: it must not fail the work it ends."""
    try:
        session.close()
    except zenoh.ZError as e:
        log.warning("closing the bus session: %s; the router drops it at its lease", e)


def _open(cfg: BusConfig, persistent: bool) -> zenoh.Session:
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg.zenoh_config(persistent))))
    except zenoh.ZError as e:
        raise FleetError("bus_unreachable", _why_not_open(cfg, e)) from e


ENDPOINT_RE = re.compile(r"^(tcp|tls|udp|quic|ws|unixsock-stream)/\S+$")


def check_endpoints(endpoints: list[str]) -> None:
    bad = [e for e in endpoints if not ENDPOINT_RE.match(e)]
    if bad:
        raise FleetError("bad_config", f"endpoint {', '.join(bad)}: give PROTOCOL/HOST:PORT, e.g. "
                         "tcp/127.0.0.1:7447, or tls/HOST:PORT with the site's CA (--bus-config)")


def _why_not_open(cfg: BusConfig, e: zenoh.ZError) -> str:
    """Tells "nothing listens there" from "a router there did not let us in", which Zenoh's error
    (a timeout, with its source path) does not."""
    said = str(e).split(" at /", 1)[0].rstrip(". ")  # Zenoh's words without its Rust source location
    head = f"cannot open a {cfg.mode} session to {', '.join(cfg.endpoints)} as {cfg.user!r}"
    if cfg.mode == "router":
        return f"{head}: {said}"
    if not any(_listening(ep) for ep in cfg.endpoints):
        return f"{head}: nothing listens there. Is the router up (`fleet up`), on that address and port?"
    return (f"{head}: a router listens there but did not let {cfg.user!r} in (Zenoh: {said}). The password or "
            "the site id (which salts the bus key) is wrong, the user is not added yet (`fleet users add`), the "
            "router speaks TLS and this is tcp/ (or its CA is not the one given), or it is another site's router")


def split_endpoint(endpoint: str) -> tuple[str, str, str]:
    """PROTOCOL/HOST:PORT[#options] as (protocol, host, port), the host as written (an IPv6 one in brackets)."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.split("#", 1)[0].rpartition(":")
    return proto, host, port


def port_open(host: str, port: int, timeout: float = 0.2) -> bool:
    """Whether a TCP connection to host:port opens within `timeout`."""
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=timeout):
            return True
    except OSError:
        return False


def _listening(endpoint: str) -> bool:
    """Whether a TCP connection to a tcp/ or tls/ endpoint's host and port opens (within 1 s)."""
    proto, host, port = split_endpoint(endpoint)
    if proto not in ("tcp", "tls") or not port.isdigit():
        return True  # another transport: say nothing about it
    return port_open(host, int(port), timeout=1.0)
