"""`fleet status`: who is online (liveliness) and the main counts."""

from __future__ import annotations

import argparse

from bus import keys
from bus.errors import FleetError
from fleet.commands.common import admin_session, emit, gateway, operator_command


def register(sub: argparse._SubParsersAction) -> None:
    operator_command(sub, "status", run, "services and robots online, and the main counts")


def run(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        online = sorted(filter(None, (keys.live_of(str(r.ok.key_expr)) for r in s.liveliness().get(keys.live_all(),
                                                                                                 timeout=2) if r.ok)))
        services = [ident for kind, ident in online if kind == "service"]
        robots = [ident for kind, ident in online if kind == "robot"]
        try:
            counts = gateway(s, "status")
        except FleetError as e:
            counts = {"error": str(e)}
    data = {"services": services, "robots": robots, "counts": counts}
    text = "\n".join([
        f"services online: {', '.join(services) or '(none)'}",
        f"robots online:   {len(robots)}" + (f" ({', '.join(robots[:10])}{' ...' if len(robots) > 10 else ''})"
                                             if robots else ""),
        *(f"{k:<18} {v}" for k, v in counts.items()),
    ])
    emit(args, data, text)
    return 0
