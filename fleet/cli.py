"""The `fleet` command: one subcommand group per module.

Each module in COMMAND_MODULES has `register(subparsers)`, which adds its parsers and sets
`func` on them; `func(args) -> int` is the exit status.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from bus.errors import FleetError
from bus.schema import SCHEMA_MESSAGE

COMMAND_MODULES = [
    "fleet.commands.up",
    "fleet.commands.status",
    "fleet.commands.users",
    "fleet.commands.requests",
    "fleet.commands.stats",
    "fleet.commands.policy",
    "fleet.commands.replay",
    "fleet.commands.export",
    "fleet.commands.service",
    "fleet.commands.certs",
    "fleet.commands.demo",
    "sim.cli",
    "fleet.commands.learner",
    "fleet.commands.report",
    "fleet.commands.imports",
    "fleet.keyspace",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fleet", description="OpenBot-Fleet on Zenoh")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def as_options(e: FleetError, args: argparse.Namespace) -> FleetError:
    """A command body's malformed fields named as the options that gave them (`episodes` as
    `--episodes`), where the command line had such options."""
    given = {name for name in vars(args) if not name.startswith("_")}
    if e.code != "invalid" or not set(e.fields) & given:
        return e
    fields = {f"--{k.replace('_', '-')}" if k in given else k: v for k, v in e.fields.items()}
    generic = e.message.endswith(SCHEMA_MESSAGE)  # bus.schema's, which names the body, not the options
    return FleetError(e.code, "malformed options; fix them and run again" if generic else e.message, fields)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except FleetError as e:
        print(f"fleet: error: {as_options(e, args)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
