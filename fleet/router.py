"""The site's Zenoh router, with user/password auth and the ACL generated from the users.

It reloads when the gateway rewrites the users file: the router session is closed and opened
again with the new dictionary and ACL, and the clients reconnect on their own (about 2 s). It
reopens the same way when Zenoh's runtime panics (`PanicWatch`).

On a site endpoint `tls/...` it listens with TLS and mutual TLS (bus/certs.py). More routers of
the same site (one per host or network, sharing the data folder's users and secrets) run with
`--name`, `--listen` and `--connect`: a router connecting to another presents the `router`
credentials, which the ACL treats as a service, since each router confines its own users itself.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path

import zenoh

from bus import acl, keys
from bus.certs import NAME_RE, ROUTER_CN, CertStore, is_ip
from bus.errors import FleetError
from bus.keys import SERVICES
from bus.runner import exit_process, setup_logging
from bus.session import split_endpoint
from bus.site import DEFAULT_PORT, Site, default_data_dir, write_private

log = logging.getLogger("router")


def router_config(site: Site, name: str = "router", listen: str | None = None,
                  connect: list[str] | None = None, write: bool = True, lease_ms: int | None = None) -> dict:
    """The Zenoh config this router opens with, generated from the site: listener, user/password
    dictionary, ACL from the users, TLS from the site's certificates, the other routers to dial.

    write: (re)writes the dictionary file it names (0600); `--print-config` passes False.
    lease_ms: how long a silent link lives (Zenoh's default 10 s); the peers of this router drop
    its links, and what was in flight on them, that long after a cut."""
    users = site.user_keys()
    service_keys = site.service_keys()
    endpoint = listen or site.config()["endpoint"]
    connect = connect or []
    plain = [e for e in connect if not e.startswith("tls/")]
    if plain:
        raise FleetError("invalid", f"--connect {plain[0]}: routers of a site dial each other over tls/ only. "
                         "The router that dials learns no user name for the other (user/password is checked by "
                         "the side that accepts), so it can admit it only by its certificate (CN=router)")
    # One dictionary file per router: routers sharing a data folder must not race on one file.
    dictionary = site.data / "router" / ("dictionary.txt" if name == "router" else f"dictionary-{name}.txt")
    if write:
        write_private(dictionary, acl.dictionary(service_keys, users))
    tls = CertStore(site.data).router_tls(name) if any(e.startswith("tls/") for e in [endpoint, *connect]) else None
    cfg = acl.router_config(endpoint, str(dictionary), service_keys["router"],
                            acl.access_control(keys.prefix(), list(SERVICES), list(users),
                                               router_cns=[ROUTER_CN] if tls else None), tls=tls)
    if connect:
        # Another router comes and goes (a link cut, a restart): keep dialling it, soon after it is back.
        cfg["connect"] = {"endpoints": connect, "timeout_ms": -1, "exit_on_failure": False,
                          "retry": {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}}
    if lease_ms is not None:
        cfg["transport"]["link"]["tx"].update(lease=lease_ms, keep_alive=4)
    return cfg


def open_router(site: Site, name: str = "router", listen: str | None = None,
                connect: list[str] | None = None, lease_ms: int | None = None) -> zenoh.Session:
    cfg = router_config(site, name, listen, connect, lease_ms=lease_ms)
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    log.info("router %s (%s) listening on %s%s with %d users", session.zid(), name, cfg["listen"]["endpoints"][0],
             f", connecting to {', '.join(connect)}" if connect else "", len(site.user_keys()))
    return session


def init_site(site: Site, host: str | None, port: int | None, tls: bool | None, dns: list[str]) -> None:
    """What `fleet up` does before it starts anything; for a site run by systemd units (deploy/systemd).
    None keeps the site's own (Site.init)."""
    site.init(port, host, tls=tls)
    proto, host, _ = split_endpoint(site.config()["endpoint"])
    if proto == "tls":
        # The router's certificate names the address clients dial: an IP address, or host names.
        ip = is_ip(host)
        CertStore(site.data).ensure_site(hosts=[host] if ip else [], dns=dns if ip else [host, *dns])


def redacted(cfg: dict) -> dict:
    """The config without the router's own password (the dictionary file stays where it is, 0600)."""
    out = json.loads(json.dumps(cfg))
    out["transport"]["auth"]["usrpwd"]["password"] = "<secrets/services.json: router>"
    return out


class PanicWatch:
    """Zenoh's runtime (Rust) at times panics in the task that reads one link (seen: an unwrap in the
    router's subscriber routing while clients declare again after a reload); the task dies, and
    with it the routing of that client's declarations, which then hangs unserved while its link
    stays up. The panic shows only on stderr: this sends the process's fd 2 through a pipe, copies
    all of it to where fd 2 went, and sets `panicked` at a Rust panic message, so that the router
    reopens and every client reconnects."""

    MARK = b" panicked at "

    def __init__(self) -> None:
        self.panicked = threading.Event()
        self._stderr = os.dup(2)
        read, write = os.pipe()
        os.dup2(write, 2)
        os.close(write)
        self._pump = threading.Thread(target=self._copy, args=(read,), name="stderr", daemon=True)
        self._pump.start()

    def _copy(self, read: int) -> None:
        tail = b""
        while chunk := os.read(read, 65536):
            os.write(self._stderr, chunk)
            if self.MARK in tail + chunk:
                self.panicked.set()
            tail = chunk[-len(self.MARK):]
        os.close(read)

    def close(self) -> None:
        """fd 2 back where it was; what is still in the pipe is copied first."""
        sys.stderr.flush()
        os.dup2(self._stderr, 2)  # the pipe's last writer gone: the copy reads to its end
        self._pump.join(5)


def run(site: Site, stop: threading.Event, poll_s: float = 0.3, name: str = "router", listen: str | None = None,
        connect: list[str] | None = None, lease_ms: int | None = None, panicked: threading.Event | None = None) -> None:
    """Serves until `stop`, reopened when the users change and when `panicked` is set (PanicWatch)."""
    panicked = panicked or threading.Event()

    def stamp() -> int:
        try:
            return site.users_path.stat().st_mtime_ns
        except FileNotFoundError:
            return 0

    while not stop.is_set():
        seen = stamp()
        session = open_router(site, name, listen, connect, lease_ms)
        while not stop.wait(poll_s) and stamp() == seen and not panicked.is_set():
            pass
        session.close()
        if stop.is_set():
            break
        if panicked.is_set():
            panicked.clear()
            log.error("the Zenoh runtime panicked (above): reopening the router, so that every client reconnects")
        else:
            log.info("users changed: reloading the router")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fleet service router")
    parser.add_argument("--data", type=Path, default=default_data_dir())
    parser.add_argument("--name", default="router", help="this router's name, for a site with several")
    parser.add_argument("--listen", help="the endpoint to listen on (default: the site's, in site.json)")
    parser.add_argument("--connect", action="append", default=[],
                        help="another router of the site, tls/HOST:PORT (repeatable)")
    parser.add_argument("--print-config", action="store_true",
                        help="print the Zenoh config this router would open with (its password redacted) and exit")
    parser.add_argument("--lease-ms", type=int, help="how long a silent link lives before it is dropped "
                        "(default Zenoh's, 10000)")
    init = parser.add_argument_group("making the site's data folder (what `fleet up` does first), then exit")
    init.add_argument("--init", action="store_true", help="create or update site.json, the service secrets and, "
                      "with --tls, the CA and the router's and services' certificates; start nothing")
    init.add_argument("--host", help="with --init: the address the router listens on (default: the site's, "
                      "or 127.0.0.1)")
    init.add_argument("--port", type=int, help=f"with --init: its port (default: the site's, or {DEFAULT_PORT})")
    init.add_argument("--tls", action=argparse.BooleanOptionalAction,
                      help="with --init: TLS with mutual TLS (default: as the site was made, TCP for a new one)")
    init.add_argument("--dns", action="append", default=[], help="with --init --tls: a host name clients dial")
    args = parser.parse_args(argv)
    if not NAME_RE.match(args.name):
        parser.error(f"--name {args.name!r}: use 1-64 of A-Za-z0-9_.-")
    site = Site(args.data.resolve())
    try:
        if args.init:
            init_site(site, args.host, args.port, args.tls, args.dns)
            print(f"site {site.site_id} in {site.data}: router endpoint {site.config()['endpoint']}")
            return 0
        if args.lease_ms is not None and not 500 <= args.lease_ms <= 600_000:
            parser.error("--lease-ms: 500 to 600000")
        cfg = router_config(site, args.name, args.listen, args.connect, write=not args.print_config,
                            lease_ms=args.lease_ms)
    except FleetError as e:
        print(f"fleet service router: {e}", file=sys.stderr)
        return 2
    if args.print_config:
        print(json.dumps(redacted(cfg), indent=2))
        return 0
    setup_logging("router")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    watch = PanicWatch()
    try:
        run(site, stop, name=args.name, listen=args.listen, connect=args.connect, lease_ms=args.lease_ms,
            panicked=watch.panicked)
    finally:
        watch.close()
    return 0


if __name__ == "__main__":
    exit_process(main())
