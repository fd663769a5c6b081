"""`fleet policy list|show|publish|promote|rollback`: versions of control policies and perception backbones."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import zenoh

from bus import client, keys
from fleet.commands.common import admin_session, emit, operator_command, table

KINDS = ["control", "perception"]
COLUMNS = ["version", "kind", "live", "parent", "episodes", "steps", "figures", "note"]


def registry(session: zenoh.Session, command: str, body: dict[str, Any] | None = None, **kw: Any) -> Any:
    return client.call(session, keys.command("registry", command), body, timeout=30.0, retry_s=10.0, **kw)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("policy", help="versions of control policies and perception backbones")
    s = p.add_subparsers(dest="action", required=True)
    operator_command(s, "list", _list, "list the versions").add_argument("--kind", default="", choices=["", *KINDS])
    operator_command(s, "show", _show, "one version, whole").add_argument("version")
    pub = operator_command(s, "publish", _publish, "publish an ONNX model as a new version")
    pub.add_argument("onnx", type=Path)
    pub.add_argument("--kind", default="control", choices=KINDS)
    pub.add_argument("--spec", type=Path, required=True, help="JSON {inputs: {name: {...}}, outputs: {...}}")
    pub.add_argument("--parent", default="")
    pub.add_argument("--figures", type=Path, help="JSON {name: number}: its evaluation figures")
    pub.add_argument("--note", default="")
    pub.add_argument("--promote", action="store_true", help="make it live at once")
    operator_command(s, "promote", _promote, "make a version live; robots switch to it").add_argument("version")
    operator_command(s, "rollback", _rollback, "go back to the previous live version").add_argument(
        "--kind", default="control", choices=KINDS)


def _rows(versions: list[dict[str, Any]]) -> str:
    rows = [{**v, "figures": " ".join(f"{k}={x:.3g}" for k, x in v["figures"].items())} for v in versions]
    return table(rows, COLUMNS)


def _list(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        versions = registry(s, "list", {"kind": args.kind})
    emit(args, versions, _rows(versions))
    return 0


def _show(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        v = registry(s, "show", {"version": args.version})
    emit(args, v, json.dumps(v, indent=2))
    return 0


def _publish(args: argparse.Namespace) -> int:
    body = {"kind": args.kind, "spec": json.loads(args.spec.read_text()), "parent": args.parent,
            "figures": json.loads(args.figures.read_text()) if args.figures else {}, "note": args.note,
            "promote": args.promote}
    with admin_session(args) as s:
        v = registry(s, "publish", body, bulk=args.onnx.read_bytes())
    emit(args, v, f"published {v['version']}" + (" (live)" if v["live"] else ""))
    return 0


def _promote(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        v = registry(s, "promote", {"version": args.version})
    emit(args, v, f"{v['version']} is live")
    return 0


def _rollback(args: argparse.Namespace) -> int:
    with admin_session(args) as s:
        v = registry(s, "rollback", {"kind": args.kind})
    emit(args, v, f"rolled back: {v['version']} is live")
    return 0
