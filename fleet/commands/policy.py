"""`fleet policy list|show|publish|promote|rollback`: versions of control policies and perception backbones."""

from __future__ import annotations

import argparse
import json
from typing import Any

import zenoh

from bus import client, keys
from fleet.commands.common import admin_session, emit, existing_file, json_object, operator_command, table

KINDS = ["control", "perception"]
COLUMNS = ["version", "kind", "live", "parent", "episodes", "steps", "figures", "note"]


def registry(session: zenoh.Session, command: str, body: dict[str, Any] | None = None, **kw: Any) -> Any:
    return client.call(session, keys.command("registry", command), body, timeout=30.0, retry_s=10.0, **kw)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("policy", help="versions of control policies and perception backbones")
    s = p.add_subparsers(dest="action", required=True)
    operator_command(s, "list", _list, "list the versions").add_argument(
        "--kind", default="", choices=KINDS, help="only the versions of this kind (default: all kinds)")
    operator_command(s, "show", _show, "one version, whole").add_argument("version", help="the version's name")
    pub = operator_command(s, "publish", _publish, "publish an ONNX model as a new version")
    pub.add_argument("onnx", type=existing_file, help="the model's .onnx file")
    pub.add_argument("--kind", default="control", choices=KINDS, help="what the model is (default %(default)s)")
    pub.add_argument("--spec", type=json_object, required=True,
                     help="its input and output spec, a JSON object {inputs: {name: {...}}, outputs: {...}}: "
                          "inline ('{\"inputs\": ...}') or the path of a JSON file")
    pub.add_argument("--parent", default="", help="the version it was trained from (default: none)")
    pub.add_argument("--figures", type=json_object, default={},
                     help="its evaluation figures, a JSON object {name: number}: inline or the path of a JSON file")
    pub.add_argument("--note", default="", help="a line for people: what changed")
    pub.add_argument("--promote", action="store_true", help="make it live at once")
    operator_command(s, "promote", _promote, "make a version live; robots switch to it").add_argument(
        "version", help="the version's name")
    operator_command(s, "rollback", _rollback, "go back to the previous live version").add_argument(
        "--kind", default="control", choices=KINDS, help="the kind to roll back (default %(default)s)")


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
    body = {"kind": args.kind, "spec": args.spec, "parent": args.parent, "figures": args.figures,
            "note": args.note, "promote": args.promote}
    model = args.onnx.read_bytes()
    with admin_session(args) as s:
        v = registry(s, "publish", body, bulk=model)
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
