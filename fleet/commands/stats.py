"""`fleet stats`: recordings per worker (number, total length, accepted, rejected)."""

from __future__ import annotations

import argparse

from fleet.commands.common import admin_session, emit, gateway, operator_command, table


def register(sub: argparse._SubParsersAction) -> None:
    operator_command(sub, "stats", run, "recordings per worker").add_argument("--user", default="",
                                                                             help="only this worker")


def run(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        stats = gateway(s, "stats", {"user": args.user})
    rows = [{"user": u, **st} for u, st in sorted(stats.items())]
    emit(args, stats, table(rows, ["user", "recordings", "total_s", "accepted", "rejected"]))
    return 0
