"""The site's Zenoh router, with user/password auth and the ACL generated from the users.

It reloads when the gateway rewrites the users file: the router session is closed and opened
again with the new dictionary and ACL, and the clients reconnect on their own (about 2 s).

On a site endpoint `tls/...` it listens with TLS and mutual TLS (fleet/certs.py). More routers of
the same site (one per host or network, sharing the data folder's users and secrets) run with
`--name`, `--listen` and `--connect`: a router connecting to another presents the `router`
credentials, which the ACL treats as a service, since each router confines its own users itself.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path

import zenoh

from fleet import acl, keys
from fleet.certs import NAME_RE, CertStore
from fleet.runner import setup_logging
from fleet.site import SERVICES, Site, default_data_dir, write_private

log = logging.getLogger("router")


def open_router(site: Site, name: str = "router", listen: str | None = None,
                connect: list[str] | None = None) -> zenoh.Session:
    users = site.user_keys()
    service_keys = site.service_keys()
    endpoint = listen or site.config()["endpoint"]
    connect = connect or []
    # One dictionary file per router: routers sharing a data folder must not race on one file.
    dictionary = site.data / "router" / ("dictionary.txt" if name == "router" else f"dictionary-{name}.txt")
    write_private(dictionary, acl.dictionary(service_keys, users))
    tls = CertStore(site.data).router_tls() if any(e.startswith("tls/") for e in [endpoint, *connect]) else None
    cfg = acl.router_config(endpoint, str(dictionary), service_keys["router"],
                            acl.access_control(keys.prefix(), list(SERVICES), list(users),
                                               router_cns=["router"] if tls else None), tls=tls)
    if connect:
        # Another router comes and goes (a link cut, a restart): keep dialling it, soon after it is back.
        cfg["connect"] = {"endpoints": connect, "timeout_ms": -1, "exit_on_failure": False,
                          "retry": {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}}
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    log.info("router %s (%s) listening on %s%s with %d users", session.zid(), name, endpoint,
             f", connecting to {', '.join(connect)}" if connect else "", len(users))
    return session


def run(site: Site, stop: threading.Event, poll_s: float = 0.3, name: str = "router", listen: str | None = None,
        connect: list[str] | None = None) -> None:
    def stamp() -> int:
        try:
            return site.users_path.stat().st_mtime_ns
        except FileNotFoundError:
            return 0

    while not stop.is_set():
        seen = stamp()
        session = open_router(site, name, listen, connect)
        while not stop.wait(poll_s) and stamp() == seen:
            pass
        session.close()
        if not stop.is_set():
            log.info("users changed: reloading the router")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fleet service router")
    parser.add_argument("--data", type=Path, default=default_data_dir())
    parser.add_argument("--name", default="router", help="this router's name, for a site with several")
    parser.add_argument("--listen", help="the endpoint to listen on (default: the site's, in site.json)")
    parser.add_argument("--connect", action="append", default=[], help="another router of the site (repeatable)")
    args = parser.parse_args(argv)
    if not NAME_RE.match(args.name):
        parser.error(f"--name {args.name!r}: use 1-64 of A-Za-z0-9_.-")
    setup_logging("router")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    run(Site(args.data.resolve()), stop, name=args.name, listen=args.listen, connect=args.connect)
    return 0


if __name__ == "__main__":
    sys.exit(main())
