"""`fleet users add|list|disable`: the workers who may join the fleet."""

from __future__ import annotations

import argparse
import getpass
import sys

from fleet.commands.common import admin_session, emit, gateway, operator_command, table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("users", help="add, list or disable workers")
    s = p.add_subparsers(dest="action", required=True)
    add = operator_command(s, "add", _add, "add a worker (password from --password-stdin or a prompt)")
    add.add_argument("name")
    add.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    operator_command(s, "list", _list, "list the workers")
    operator_command(s, "disable", _disable, "disable a worker: the router refuses them from then on").add_argument(
        "name")


def _add(args: argparse.Namespace) -> int:
    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {args.name}: ")
    with admin_session(args) as s:
        res = gateway(s, "user.add", {"name": args.name, "password": password})
    emit(args, res, f"added {res['name']}")
    return 0


def _list(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        users = gateway(s, "user.list")
    emit(args, users, table(users, ["name", "disabled", "recordings", "total_s", "accepted", "rejected"]))
    return 0


def _disable(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        res = gateway(s, "user.disable", {"name": args.name})
    emit(args, res, f"disabled {res['name']}")
    return 0
