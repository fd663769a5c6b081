"""The `fleet` command: one subcommand group per module.

Each module in COMMAND_MODULES has `register(subparsers)`, which adds its parsers and sets
`func` on them; `func(args) -> int` is the exit status.

Exit status: 0 on success; 2 on a user error (bad arguments or values, a missing file, no site
running, a command the site refused), said in one line on stderr as `fleet <command>: error: ...`;
a command's own documented codes otherwise (`fleet up`: 1 when a service died; `fleet docs --check`:
1 when the page is stale); 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from bus.errors import FleetError
from bus.schema import SCHEMA_MESSAGE

#: The module that registers each command, so that `fleet CMD` imports only CMD's (`fleet users` need not
#: load mujoco, torch's neighbours or the exporters' codecs); a name not here (a typo) loads every module,
#: so that argparse lists the commands there are (tests/cli checks each module registers its names).
MODULE_OF = {
    "up": "fleet.commands.up", "status": "fleet.commands.status", "users": "fleet.commands.users",
    "requests": "fleet.commands.requests", "stats": "fleet.commands.stats", "policy": "fleet.commands.policy",
    "replay": "fleet.commands.replay", "record": "fleet.commands.replay", "export": "fleet.commands.export",
    "service": "fleet.commands.service", "certs": "fleet.commands.certs", "demo": "fleet.commands.demo",
    "sim": "sim.cli", "eval": "fleet.commands.learner", "learner": "fleet.commands.learner",
    "report": "fleet.commands.report", "import": "fleet.commands.imports", "docs": "fleet.keyspace",
}
COMMAND_MODULES = list(dict.fromkeys(MODULE_OF.values()))  # in the order `fleet --help` lists them


def build_parser(modules: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole command tree (or only `modules`' commands); each leaf parser's `_prog` default names
    it in error messages (`fleet users add`)."""
    parser = argparse.ArgumentParser(prog="fleet", description="OpenBot-Fleet on Zenoh")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in modules or COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    _name_leaves(parser)
    return parser


def _name_leaves(parser: argparse.ArgumentParser) -> None:
    groups = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not groups:
        parser.set_defaults(_prog=parser.prog)
    for group in groups:
        for child in group.choices.values():
            _name_leaves(child)


def _parser_for(argv: list[str]) -> argparse.ArgumentParser:
    first = argv[0] if argv else ""
    module = MODULE_OF.get(first)
    return build_parser([module] if module in COMMAND_MODULES else None)


def as_options(e: FleetError, args: argparse.Namespace) -> FleetError:
    """A command body's malformed fields named as the options that gave them (`episodes` as
    `--episodes`), where the command line had such options."""
    given = {name for name in vars(args) if not name.startswith("_")}
    if e.code != "invalid" or not set(e.fields) & given:
        return e
    fields = {f"--{k.replace('_', '-')}" if k in given else k: v for k, v in e.fields.items()}
    generic = e.message.endswith(SCHEMA_MESSAGE)  # bus.schema's, which names the body, not the options
    return FleetError(e.code, "malformed options; fix them and run again" if generic else e.message, fields)


def _said(prog: str, message: str) -> str:
    """`message` without a leading `<command>: ` that the line's own `fleet <command>:` already says
    (the learner's and pretraining's messages carry one for their `python -m` entry points)."""
    head = f"{prog.split()[-1]}: "
    return message[len(head):] if message.startswith(head) else message


def _file_error(e: OSError) -> str:
    if e.filename is not None and e.strerror:
        return f"{e.filename}: {e.strerror}; check the path and run again"
    return str(e)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parser_for(argv).parse_args(argv)  # argparse's own errors: usage and the error line, exit 2
    prog = getattr(args, "_prog", "fleet")
    try:
        return int(args.func(args) or 0)
    except FleetError as e:  # refused by a service, or a user error found on this side
        message = str(as_options(e, args))
    except SystemExit as e:
        if not isinstance(e.code, str):  # an exit status (a service run in the foreground), as it is
            raise
        message = _said(prog, e.code)  # a command's "what is wrong; what to do"
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError, FileExistsError) as e:
        message = _file_error(e)  # a path given that is not there or not ours to use
    except KeyboardInterrupt:
        return 130
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
