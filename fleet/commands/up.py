"""`fleet up`: start the site (router + services) on this machine and supervise it."""

from __future__ import annotations

import argparse
import signal
import threading

from fleet.certs import CertStore, is_ip
from fleet.commands.common import add_data_arg
from fleet.launcher import Supervisor, core_processes
from fleet.site import DEFAULT_PORT, Site


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start the router and the services, and watch them until Ctrl-C")
    add_data_arg(p)
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="the router's TCP port on 127.0.0.1")
    p.add_argument("--host", default="127.0.0.1", help="the address the router listens on")
    p.add_argument("--tls", action="store_true",
                   help="TLS with mutual TLS on the router (makes the CA and certificates in <data>/certs/ if missing)")
    p.add_argument("--dns", action="append", default=[], help="with --tls: a host name clients dial (repeatable)")
    p.add_argument("--restart", action="store_true", help="restart a service that dies (it is still reported)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    site = Site(args.data.resolve())
    site.init(args.port, args.host, tls=args.tls)
    if args.tls:
        # The router's certificate names the address clients dial: an IP address, or a host name.
        ip = is_ip(args.host)
        CertStore(site.data).ensure_site(hosts=[args.host] if ip else [],
                                         dns=args.dns if ip else [args.host, *args.dns])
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
