"""`fleet stats`: recordings per worker (number, total length, accepted, rejected)."""

from __future__ import annotations

import argparse

from fleet.commands.common import add_data_arg, add_json_arg, admin_session, emit, gateway, table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("stats", help="recordings per worker")
    add_data_arg(p)
    add_json_arg(p)
    p.add_argument("--user", default="", help="only this worker")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        stats = gateway(s, "stats", {"user": args.user})
    rows = [{"user": u, **st} for u, st in sorted(stats.items())]
    emit(args, stats, table(rows, ["user", "recordings", "total_s", "accepted", "rejected"]))
    return 0
