"""What the subcommands share: the data folder option, an admin session, output as text or JSON."""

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


def operator_command(group: argparse._SubParsersAction, name: str, func: Callable[[argparse.Namespace], int],
                     help: str) -> argparse.ArgumentParser:
    """A subcommand that talks to the site as its operator: it takes --data and --json."""
    p = group.add_parser(name, help=help)
    add_data_arg(p)
    add_json_arg(p)
    p.set_defaults(func=func)
    return p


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
