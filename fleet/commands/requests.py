"""`fleet requests create|list|cancel`: recording requests for the fleet's workers."""

from __future__ import annotations

import argparse

from fleet.commands.common import admin_session, emit, gateway, operator_command, table

STATUSES = ["open", "closed", "cancelled", "expired"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("requests", help="create, list or cancel recording requests")
    s = p.add_subparsers(dest="action", required=True)
    c = operator_command(s, "create", _create, "ask workers for recordings")
    c.add_argument("--task", required=True, help="what the worker should do, in words")
    c.add_argument("--users", default="*", help="comma-separated permitted users, or * for all")
    c.add_argument("--episodes", type=int, default=1, help="recordings wanted in all (default %(default)s)")
    c.add_argument("--policy", default="teleop", help="teleop, or the policy version the robots run")
    c.add_argument("--expires-s", type=float, default=24 * 3600.0,
                   help="seconds until the request expires (default %(default)s: a day)")
    c.add_argument("--lease-s", type=float, default=120.0, help="how long a claim holds without renewal")
    c.add_argument("--id", default="", help="the request id (default: generated)")
    lst = operator_command(s, "list", _list, "list the requests")
    lst.add_argument("--status", default="", choices=STATUSES, help="only the requests in this state (default: all)")
    cancel = operator_command(s, "cancel", _cancel, "cancel a request and its claims")
    cancel.add_argument("request_id", help="the request's id (`fleet requests list` shows them)")
    cancel.add_argument("--drain", action="store_true", help="keep the active claims: robots upload what they started")


def _create(args: argparse.Namespace) -> int:
    body = {"request_id": args.id, "policy": args.policy, "task": args.task,
            "users": [u.strip() for u in args.users.split(",") if u.strip()], "episodes": args.episodes,
            "expires_s": args.expires_s, "lease_s": args.lease_s}
    with admin_session(args) as s:
        req = gateway(s, "request.create", body)
    emit(args, req, f"created request {req['request_id']} for {','.join(req['users'])}")
    return 0


def _list(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        reqs = gateway(s, "request.list", {"status": args.status})
    emit(args, reqs, table(reqs, ["request_id", "status", "policy", "episodes", "done", "claims", "free",
                                  "users", "task"]))
    return 0


def _cancel(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        req = gateway(s, "request.cancel", {"request_id": args.request_id, "drain": args.drain})
    emit(args, req, f"request {req['request_id']} is {req['status']}")
    return 0
