"""`fleet service NAME`: run one part of the site in the foreground (what `fleet up` launches)."""

from __future__ import annotations

import argparse
import importlib

from bus.runner import exit_process

SERVICES = {"router": "fleet.router", "gateway": "services.fleet_gateway.shell",
            "registry": "services.registry.shell", "dashboard": "services.dashboard.shell",
            "learner": "services.learner.online", "labeler": "services.labeler.shell"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("service", help="run one service in the foreground")
    p.add_argument("name", choices=sorted(SERVICES), help="the service to run")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="the service's own options (--data, ...)")
    # a service's process ends as its own `python -m` entry point does (bus.runner.exit_process)
    p.set_defaults(func=lambda a: exit_process(importlib.import_module(SERVICES[a.name]).main(a.rest)))
