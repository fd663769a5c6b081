"""`fleet demo`: the whole loop on one machine (see fleet/demo.py)."""

from __future__ import annotations

import argparse
import signal
import threading
from dataclasses import asdict, fields

from fleet.commands.common import add_data_arg
from fleet.demo import DemoConfig, run
from fleet.site import DEFAULT_PORT, Site


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole loop: site, learner and simulated robots, learning online")
    add_data_arg(p)
    p.add_argument("--port", type=int, default=DEFAULT_PORT)
    for f in fields(DemoConfig):
        flag = f"--{f.name.replace('_', '-')}"
        if f.type in ("bool", "bool | None"):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            p.add_argument(flag, type=type(f.default), default=f.default)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    site = Site(args.data.resolve())
    site.init(args.port)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return run(site, DemoConfig(**{k: getattr(args, k) for k in asdict(DemoConfig())}), stop)
