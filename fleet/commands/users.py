"""`fleet users add|list|disable|enable|password`: the workers who may join the fleet."""

from __future__ import annotations

import argparse
import getpass
import sys

from fleet.commands.common import admin_session, emit, gateway, operator_command, table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("users", help="add, list, disable or enable workers, or change a password")
    s = p.add_subparsers(dest="action", required=True)
    for name, say in (("add", "add a worker (password from --password-stdin or a prompt)"),
                      ("password", "give a worker a new password (the old one stops working)")):
        cmd = operator_command(s, name, _with_password, say)
        cmd.add_argument("name")
        cmd.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    operator_command(s, "list", _list, "list the workers")
    operator_command(s, "disable", _switch, "disable a worker: the router refuses them from then on").add_argument(
        "name")
    operator_command(s, "enable", _switch, "let a disabled worker in again").add_argument("name")


def _read_password(args: argparse.Namespace) -> str:
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\n")
    return getpass.getpass(f"password for {args.name}: ")


def _with_password(args: argparse.Namespace) -> int:
    """`add` and `password`: the gateway command with the name and a password read here."""
    password = _read_password(args)
    with admin_session(args) as s:
        res = gateway(s, f"user.{args.action}", {"name": args.name, "password": password})
    emit(args, res, f"added {res['name']}" if args.action == "add" else f"new password for {res['name']}")
    return 0


def _list(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        users = gateway(s, "user.list")
    emit(args, users, table(users, ["name", "disabled", "recordings", "total_s", "accepted", "rejected"]))
    return 0


def _switch(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        res = gateway(s, f"user.{args.action}", {"name": args.name})
    emit(args, res, f"{args.action}d {res['name']}")
    return 0
