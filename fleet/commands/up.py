"""`fleet up`: start the site (router + services) on this machine and supervise it."""

from __future__ import annotations

import argparse
import signal
import threading

from bus.site import DEFAULT_PORT, Site
from fleet.commands.common import add_data_arg
from fleet.launcher import Supervisor, core_processes
from fleet.router import init_site


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start the router and the services, and watch them until Ctrl-C")
    add_data_arg(p)
    p.add_argument("--port", type=int,
                   help=f"the router's TCP port (default: the site's, or {DEFAULT_PORT} for a new one)")
    p.add_argument("--host", help="the address the router listens on (default: the site's, or 127.0.0.1)")
    p.add_argument("--tls", action=argparse.BooleanOptionalAction,
                   help="TLS with mutual TLS on the router (makes the CA and certificates in <data>/certs/ "
                        "if missing); default: as the site was made, TCP for a new one")
    p.add_argument("--dns", action="append", default=[], help="with --tls: a host name clients dial (repeatable)")
    p.add_argument("--restart", action="store_true", help="restart a service that dies (it is still reported)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    site = Site(args.data.resolve())
    init_site(site, args.host, args.port, args.tls, args.dns)
    sup = Supervisor(site, core_processes(site), restart=args.restart)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print(f"fleet: data in {site.data}, logs in {site.data / 'logs'}, router on {site.config()['endpoint']}")
    try:
        sup.start()
        for name, r in sup.running.items():
            print(f"  {name:<10} pid {r.proc.pid}")
        url = sup.dashboard_url()
        print(f"fleet: the dashboard is at {url}" if url else
              f"fleet: the dashboard has not said where it serves yet; see {site.log_path('dashboard')}")
        print("fleet: up; `fleet status` shows it, Ctrl-C stops it", flush=True)
        rc = sup.watch(stop)
    finally:
        sup.stop_all()
    print("fleet: stopped" + (f"; failed: {', '.join(sup.failed)}" if sup.failed else ""))
    return rc
