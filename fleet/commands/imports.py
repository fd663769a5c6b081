"""`fleet import openbot PATH`: the OpenBot app's recordings as fleet recordings (docs/import.md).

Filed as a worker's through the site's own flow (fleet.importers.filing: a teleop request for as many
episodes as there are recordings the gateway's checks accept, each claimed and uploaded as the
worker), or with `--out DIR` only written as MCAP files, without a site.

Every recording is converted and checked (bus.recording.inspect, the gateway's own checks) before
anything is asked of the site, so the request is for exactly the recordings that will be uploaded.
Exit status: 0 when every recording was written or accepted; 1 when some were skipped or refused
(each is listed with why); 2 when PATH is not an OpenBot data set or an option is wrong.
"""

from __future__ import annotations

import argparse
import getpass
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from bus import keys
from bus.errors import FleetError
from bus.progress import bar as progress_bar
from bus.recording import inspect
from bus.session import close_session, open_session
from bus.site import Site
from fleet.commands.common import add_data_arg, add_json_arg, admin_session, emit, gateway
from fleet.importers import openbot
from fleet.importers.filing import RequestFiling, worker_config


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import", help="recordings made elsewhere, converted and filed as a worker's")
    s = p.add_subparsers(dest="action", required=True)
    ob = s.add_parser("openbot", help="the OpenBot Android app's recorded data (sensor_data/ and images/ per "
                      "recording), filed as a worker's teleop episodes")
    ob.add_argument("path", type=Path, help="a recording's folder (Documents/OpenBot/<yyyyMMdd_HHmmss>) or the app's "
                    "zip of it, or a folder of them down to 3 levels (dataset/train_data/<session>/<recording>)")
    add_data_arg(ob)
    add_json_arg(ob)
    ob.add_argument("--out", type=Path, help="only write <name>.mcap files to this folder; no site is asked")
    ob.add_argument("--user", default="", help="the worker whose recordings they become (needed without --out; "
                    "with it, the user their metadata names, default openbot)")
    ob.add_argument("--password-file", type=Path, help="a file holding the worker's password (default: asked)")
    ob.add_argument("--bus-config", type=Path, help="a BusConfig JSON (`fleet certs robot`) for a TLS site: its "
                    "endpoints and TLS files; the user and key are --user's")
    ob.add_argument("--robot", default="openbot", help="the robot the episodes name (default: openbot)")
    ob.add_argument("--task", default="", help="the request's task (default: 'OpenBot recordings from <PATH>')")
    ob.add_argument("--images", choices=("auto", "preview", "crop"), default="auto",
                    help="which frames: the camera's <frame>_preview.jpeg or the policy's <frame>_crop.jpeg "
                    "(default: preview where the recording has them)")
    ob.add_argument("--max-fps", type=float, default=10.0,
                    help="at most this many steps a second, as the fleet's robots step (default 10; 0: every frame)")
    ob.set_defaults(func=_openbot)


def _openbot(args: argparse.Namespace) -> int:
    if args.max_fps < 0:
        raise FleetError("invalid", "malformed options; fix them and run again", {"--max-fps": "must be 0 or more"})
    if args.out is None and not args.user:
        raise FleetError("invalid", "give --user (the worker to file the recordings as; the site is --data's), or "
                         "--out DIR to only write the MCAP files")
    user, robot = args.user or "openbot", args.robot
    for name, what in ((user, "--user"), (robot, "--robot")):
        try:
            keys.check_name(name, what)
        except ValueError as e:
            raise FleetError("invalid", str(e), {what: "not a valid name"}) from None
    sources, incomplete = openbot.find(args.path)
    task = args.task or f"OpenBot recordings from {args.path.resolve().name}"
    results = [{"name": name, "status": "skipped", "reason": f"lacks {', '.join(lacks)}"} for name, lacks in incomplete]
    summary: dict[str, Any] = {"path": str(args.path), "user": user, "robot": robot, "task": task}
    if args.out is not None:
        summary["out"] = str(args.out)
        results += _write_files(args, sources, openbot.Filing(user, robot, task))
    else:
        results += _file_at_site(args, sources, user, robot, task, summary)
    counts: dict[str, int] = {}
    for r in results:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    summary.update(recordings=results, counts=counts)
    emit(args, summary, _text(summary))
    return 0 if all(r["status"] in ("written", "accepted") for r in results) else 1


def _converted(args: argparse.Namespace, sources: list[openbot.Source], filing: openbot.Filing,
               results: list[dict[str, Any]]) -> Iterator[tuple[openbot.Recording, bytes]]:
    """Each recording read and written as the fleet's MCAP; those that fail go to `results` as skipped."""
    with progress_bar(total=len(sources), unit="rec", desc="converting") as bar:
        for src in sources:
            try:
                rec = openbot.read(src, args.images, args.max_fps)
                data = openbot.mcap(rec, filing)
            except (openbot.ConversionError, OSError) as e:
                results.append({"name": src.name, "status": "skipped", "reason": f"not converted: {e}"})
            else:
                yield rec, data
            bar.update()


def _write_files(args: argparse.Namespace, sources: list[openbot.Source], filing: openbot.Filing) -> list[dict]:
    out: Path = args.out
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(".*.mcap.tmp"):  # an earlier run's, killed mid-write
        stale.unlink()
    results: list[dict[str, Any]] = []
    for rec, data in _converted(args, sources, filing, results):
        path = out / f"{rec.name}.mcap"
        _write_whole(path, data)
        results.append({**rec.summary(), "status": "written", "file": str(path), "bytes": len(data),
                        "gateway_would_refuse": inspect(data).rejection or ""})
    if created and not any(out.iterdir()):
        out.rmdir()  # nothing converted: leave no trace
    return results


def _write_whole(path: Path, data: bytes) -> None:
    """The file appears whole or not at all."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def _password(args: argparse.Namespace) -> str:
    if args.password_file is None:
        if not sys.stdin.isatty():  # getpass without a terminal reads whatever stdin is, or ends in EOFError
            raise FleetError("invalid", f"the password for {args.user} must come from a terminal (a prompt asks for "
                             "it) or from --password-file FILE")
        return getpass.getpass(f"password for {args.user}: ")
    try:
        return args.password_file.read_text().strip()
    except OSError as e:
        raise FleetError("invalid", f"cannot read --password-file {args.password_file}: {e.strerror}",
                         {"--password-file": "unreadable"}) from None


def _file_at_site(args: argparse.Namespace, sources: list[openbot.Source], user: str, robot: str, task: str,
                  summary: dict[str, Any]) -> list[dict]:
    data = args.data.resolve()
    Site(data).config()  # no site there: said before the password is asked
    cfg = worker_config(data, user, _password(args), args.bus_config)
    results: list[dict[str, Any]] = []
    with admin_session(args) as admin:
        worker = open_session(cfg)
        try:
            filing = RequestFiling(lambda command, body: gateway(admin, command, body), worker, user, robot)
            filing.check_login()
            ready: list[openbot.Recording] = []
            for rec, data in _converted(args, sources, openbot.Filing(user, robot, task), results):
                refused = inspect(data).rejection  # the gateway's own checks, before anything is asked of it
                if refused:
                    results.append({**rec.summary(), "status": "refused",
                                    "reason": f"the gateway refuses it: {refused}"})
                else:
                    ready.append(rec)
            if ready:
                summary["request_id"] = filing.open(task, len(ready))
                try:
                    results += _upload(filing, ready, user, robot, task)
                finally:
                    summary["request_status"] = filing.close()
        finally:
            close_session(worker)
    return results


def _upload(filing: RequestFiling, ready: list[openbot.Recording], user: str, robot: str, task: str) -> list[dict]:
    results = []
    with progress_bar(total=len(ready), unit="ep", desc="uploading") as bar:
        for rec in ready:
            def build(request_id: str, claim_id: str, rec: openbot.Recording = rec) -> bytes:
                return openbot.mcap(rec, openbot.Filing(user, robot, task, request_id, claim_id))

            filed = filing.file(rec.name, build)
            entry: dict[str, Any] = {**rec.summary(), "status": "accepted" if filed.accepted else "refused",
                                     "sha": filed.sha}
            if not filed.accepted:
                entry["reason"] = filed.reason
            results.append(entry)
            bar.update()
    return results


def _text(summary: dict[str, Any]) -> str:
    lines = []
    for r in summary["recordings"]:
        head = f"{r['name']}  {r['status']}"
        if "steps" in r:
            head += (f"  {r['steps']} steps  {r['duration_s']:.1f} s  {r['start_goal_m']:.1f} m  "
                     f"poses: {r['pose_source'] or 'none'}")
        if r.get("file"):
            head += f"  {r['file']}"
        if r.get("sha"):
            head += f"  {r['sha'][:12]}"
        lines.append(head)
        for why in (r.get("reason"), r.get("gateway_would_refuse") and f"the gateway would refuse it: "
                    f"{r['gateway_would_refuse']}", *r.get("notes", [])):
            if why:
                lines.append(f"  {why}")
    counts = ", ".join(f"{n} {k}" for k, n in sorted(summary["counts"].items()))
    where = summary.get("out") or (f"request {summary['request_id']} ({summary.get('request_status', '')}) for "
                                   f"{summary['user']}" if summary.get("request_id") else "nothing filed")
    lines.append(f"{counts}; {where}")
    return "\n".join(lines)
