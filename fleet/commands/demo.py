"""`fleet demo`: the whole loop on one machine (see fleet/demo.py)."""

from __future__ import annotations

import argparse
import signal
import threading
from dataclasses import asdict, fields

from bus.site import DEFAULT_PORT, Site
from fleet.commands.common import add_data_arg
from fleet.demo import HELP, DemoConfig, run


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole loop: site, learner and simulated robots, learning online")
    add_data_arg(p)
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="the router's TCP port (default %(default)s)")
    for f in fields(DemoConfig):
        flag, say = f"--{f.name.replace('_', '-')}", HELP[f.name]
        if f.type in ("bool", "bool | None"):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default, help=say)
        else:
            p.add_argument(flag, type=type(f.default), default=f.default, help=f"{say} (default %(default)s)")
    p.set_defaults(func=_run, parser=p)


def _run(args: argparse.Namespace) -> int:
    try:
        cfg = DemoConfig(**{k: getattr(args, k) for k in asdict(DemoConfig())})
    except ValueError as e:
        args.parser.error(str(e))  # before anything is made in --data
    site = Site(args.data.resolve())
    site.init(args.port)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return run(site, cfg, stop)
