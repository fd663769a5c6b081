"""The site's Zenoh router, with user/password auth and the ACL generated from the users.

It reloads when the gateway rewrites the users file: the router session is closed and opened
again with the new dictionary and ACL, and the clients reconnect on their own (about 2 s).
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
from fleet.runner import setup_logging
from fleet.site import SERVICES, Site, default_data_dir, write_private

log = logging.getLogger("router")


def open_router(site: Site) -> zenoh.Session:
    users = site.user_keys()
    service_keys = site.service_keys()
    dictionary = site.data / "router" / "dictionary.txt"
    write_private(dictionary, acl.dictionary({k: v for k, v in service_keys.items() if k != "router"}, users))
    cfg = acl.router_config(
        site.config()["endpoint"], str(dictionary), service_keys["router"],
        acl.access_control(keys.prefix(), [s for s in SERVICES if s != "router"], list(users)))
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    log.info("router %s listening on %s with %d users", session.zid(), site.config()["endpoint"], len(users))
    return session


def run(site: Site, stop: threading.Event, poll_s: float = 0.3) -> None:
    def stamp() -> int:
        try:
            return site.users_path.stat().st_mtime_ns
        except FileNotFoundError:
            return 0

    while not stop.is_set():
        seen = stamp()
        session = open_router(site)
        while not stop.wait(poll_s) and stamp() == seen:
            pass
        session.close()
        if not stop.is_set():
            log.info("users changed: reloading the router")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fleet service router")
    parser.add_argument("--data", type=Path, default=default_data_dir())
    args = parser.parse_args(argv)
    setup_logging("router")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    run(Site(args.data.resolve()), stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
