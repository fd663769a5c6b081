"""`fleet users add|list|disable|enable|password`: the workers who may join the fleet."""

from __future__ import annotations

import argparse
import getpass
import sys

from fleet.commands.common import admin_session, emit, gateway, needs_site, operator_command, table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("users", help="add, list, disable or enable workers, or change a password")
    s = p.add_subparsers(dest="action", required=True)
    for name, say in (("add", "add a worker (password from a prompt on the terminal, or --password-stdin)"),
                      ("password", "give a worker a new password (the old one stops working)")):
        cmd = operator_command(s, name, _with_password, say)
        cmd.add_argument("name", help="the worker's user name")
        cmd.add_argument("--password-stdin", action="store_true",
                         help="read the password from the first line of standard input (for scripts; "
                              "without it, a prompt on the terminal asks)")
        needs_site(cmd, "--password-stdin")  # with a prompt, the missing terminal is said first
    operator_command(s, "list", _list, "list the workers")
    operator_command(s, "disable", _switch, "disable a worker: the router refuses them from then on").add_argument(
        "name", help="the worker's user name")
    operator_command(s, "enable", _switch, "let a disabled worker in again").add_argument(
        "name", help="the worker's user name")


def _check_password_source(args: argparse.Namespace) -> None:
    """Before anything is asked of the site: a prompt needs a terminal (getpass without one ends in
    EOFError, or reads a pipe the user did not mean as a password)."""
    if not args.password_stdin and not sys.stdin.isatty():
        raise SystemExit(f"the password for {args.name} must come from a terminal (a prompt asks for it), or "
                         "from standard input with --password-stdin: `echo \"$PASSWORD\" | fleet users "
                         f"{args.action} {args.name} --password-stdin`")


def _read_password(args: argparse.Namespace) -> str:
    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
        if not password:
            raise SystemExit("--password-stdin: standard input gave no password; pipe it in as its first line")
        return password
    try:
        return getpass.getpass(f"password for {args.name}: ")
    except EOFError:  # Ctrl-D at the prompt
        raise SystemExit(f"no password given for {args.name}; nothing changed") from None


def _with_password(args: argparse.Namespace) -> int:
    """`add` and `password`: the gateway command with the name and a password read here."""
    _check_password_source(args)
    with admin_session(args) as s:  # the site first: no password is asked of a user for a site that is down
        password = _read_password(args)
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
