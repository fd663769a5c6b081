"""What the subcommands share: the data folder option, an admin session, output as text or JSON, and
the argument types that turn a malformed value into argparse's exit 2 with what to give instead.

A command body that finds a user error itself (a bad value argparse could not check, a file that is not
what it should be) raises `SystemExit("what is wrong; what to do")` or a FleetError: `fleet.cli.main`
prints either as `fleet <command>: error: ...` and exits 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from bus import client
from bus.errors import FleetError
from bus.session import close_session, open_session
from bus.site import Site, default_data_dir


def add_data_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, default=default_data_dir(),
                   help="the site's data folder (default: $FLEET_DATA or ./fleet-data)")


def add_json_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON for scripts")


def needs_site(p: argparse.ArgumentParser, *with_args: str) -> None:
    """Marks a subcommand that talks to the running site (with `with_args` added, where it does only with
    them, as `export recordings --bus`): with no site it fails at once with `admin_session`'s "not
    running" error. tests/cli walks the parser for these marks."""
    p.set_defaults(_needs_site=list(with_args))


def operator_command(group: argparse._SubParsersAction, name: str, func: Callable[[argparse.Namespace], int],
                     help: str) -> argparse.ArgumentParser:
    """A subcommand that talks to the site as its operator: it takes --data and --json."""
    p = group.add_parser(name, help=help)
    add_data_arg(p)
    add_json_arg(p)
    needs_site(p)
    p.set_defaults(func=func)
    return p


def positive_int(text: str) -> int:
    """An argparse type: a whole number, at least 1 (a count of episodes, worlds, updates)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number, at least 1") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: give at least 1")
    return n


def existing_file(text: str) -> Path:
    """An argparse type: a file that is there (refused at once, not after the work before reading it)."""
    return _existing(text, folder=False)


def existing_dir(text: str) -> Path:
    """An argparse type: a folder that is there."""
    return _existing(text, folder=True)


def _existing(text: str, folder: bool) -> Path:
    path = Path(text)
    if not (path.is_dir() if folder else path.is_file()):
        kind, other = ("folder", "file") if folder else ("file", "folder")
        what = f"a {other}, not a {kind}" if path.exists() else f"no such {kind}"
        raise argparse.ArgumentTypeError(f"{text}: {what}; give the path of an existing {kind}")
    return path


def json_object(text: str) -> dict[str, Any]:
    """An argparse type: a JSON object given inline (`'{"a": 1}'`) or as the path of a JSON file.

    Text that starts with `{` (or `[`, to say that it is not an object) is taken as inline JSON;
    anything else as a path, so that a typo in either says which it was read as."""
    if text.lstrip()[:1] in ("{", "["):
        source, raw = "inline JSON", text
    else:
        path = Path(text)
        if not path.is_file():
            raise argparse.ArgumentTypeError(
                f"{text!r}: neither inline JSON (it does not start with '{{') nor an existing file; give a "
                "JSON object such as '{\"name\": ...}' or the path of a .json file")
        source = str(path)
        try:
            raw = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise argparse.ArgumentTypeError(f"{text}: cannot read it ({e})") from None
    try:
        value = json.loads(raw)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{source} is not valid JSON ({e}); give a JSON object") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{source} is JSON but not an object ({type(value).__name__}); "
                                         "give a JSON object {...}")
    return value


@contextmanager
def admin_session(args: argparse.Namespace) -> Iterator[zenoh.Session]:
    """A session as the site's operator (the `admin` credentials in the data folder)."""
    site = Site(args.data.resolve())
    try:
        session = open_session(site.bus("admin"))
    except FleetError as e:
        raise _stopped(site) or e from None
    try:
        yield session
    finally:
        close_session(session)


def _stopped(site: Site) -> FleetError | None:
    """The site's own word that it is not running: `fleet up`'s pids file names a router that is gone."""
    try:
        pid = int(json.loads(site.pids_path.read_text())["router"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    try:
        os.kill(pid, 0)
        return None
    except ProcessLookupError:
        return FleetError("bus_unreachable", f"the site in {site.data} is not running (its router, pid {pid}, has "
                          f"stopped); start it with `fleet up --data {site.data}`")
    except PermissionError:
        return None


def gateway(session: zenoh.Session, command: str, body: dict[str, Any] | None = None) -> Any:
    """An operator's call to the gateway; rides out a router reload."""
    return client.gateway(session, command, body, timeout=5.0, retry_s=10.0)


def emit(args: argparse.Namespace, data: Any, text: str) -> None:
    sys.stdout.write((json.dumps(data, indent=2, sort_keys=True) if args.json else text) + "\n")


def table(rows: list[dict[str, Any]], columns: list[str]) -> str:
    if not rows:
        return "(none)"
    cells = [[_fmt(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    line = "  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))
    return "\n".join([line] + ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells])


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.1f}"
    if isinstance(v, list):
        return ",".join(map(str, v))
    return "" if v is None else str(v)
