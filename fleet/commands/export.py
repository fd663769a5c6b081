"""`fleet export recordings|journal`: the site's data as files Foxglove and LeRobot open."""

from __future__ import annotations

import argparse
from contextlib import ExitStack
from pathlib import Path

from tqdm import tqdm

from bus.progress import bar as progress_bar
from fleet.commands.common import add_data_arg, add_json_arg, admin_session, emit, needs_site
from fleet.export.foxglove import export_journal, recording_name, write_recording
from fleet.export.lerobot import LeRobotWriter, SkipEpisode
from fleet.export.source import BusSource, EpisodeSource, OfflineSource, recordings


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="recordings and journals as files Foxglove or LeRobot open")
    s = p.add_subparsers(dest="action", required=True)
    rec = s.add_parser("recordings", help="the accepted episodes, as Foxglove MCAP files or a LeRobot v3.0 data set")
    add_data_arg(rec)
    add_json_arg(rec)
    rec.add_argument("--out", type=Path, required=True,
                     help="a folder: <user>/<robot>-<request>-<sha8>.mcap files, or the data set's root")
    rec.add_argument("--user", default="", help="only this worker's episodes")
    rec.add_argument("--format", choices=("mcap", "lerobot"), default="mcap",
                     help="mcap: one Foxglove MCAP file per episode (the default); lerobot: a LeRobot v3.0 data set")
    rec.add_argument("--bus", action="store_true",
                     help="ask the running site over the bus instead of reading its data folder")
    needs_site(rec, "--bus")
    rec.set_defaults(func=_recordings)

    jr = s.add_parser("journal", help="a service's journal as one Foxglove MCAP file (events and a log)")
    jr.add_argument("service", help="the service whose journal to export (a folder <data>/<service>/journal)")
    add_data_arg(jr)
    add_json_arg(jr)
    jr.add_argument("--out", type=Path, required=True, help="the MCAP file to write")
    jr.set_defaults(func=_journal)


def _recordings(args: argparse.Namespace) -> int:
    with ExitStack() as stack:
        source: EpisodeSource = (BusSource(stack.enter_context(admin_session(args))) if args.bus
                                 else OfflineSource(args.data.resolve()))
        episodes = source.episodes(args.user)
        # on a terminal only (disable=None), and never under --json: the output is for a script then
        bar = stack.enter_context(progress_bar(total=len(episodes), unit="ep", disable=True if args.json else None))
        summary = (_lerobot if args.format == "lerobot" else _mcap)(args.out, source, episodes, bar)
    summary = {"format": args.format, "out": str(args.out), **summary}
    text = f"exported {summary['episodes']} of {len(episodes)} accepted episodes to {args.out}"
    if summary["skipped"]:
        text += "\nskipped:\n" + "\n".join(f"  {s['sha'][:12]}  {s['reason']}" for s in summary["skipped"])
    emit(args, summary, text)
    return 0


def _mcap(out: Path, source: EpisodeSource, episodes: list[dict], bar: tqdm) -> dict:
    files = []
    for ep, data in recordings(source, episodes):
        path = out / recording_name(ep)
        counts = write_recording(data, ep["sha"], path)
        files.append({"sha": ep["sha"], "path": str(path), "messages": sum(counts.values())})
        bar.update()
    return {"episodes": len(files), "files": files, "skipped": []}


def _lerobot(out: Path, source: EpisodeSource, episodes: list[dict], bar: tqdm) -> dict:
    writer = LeRobotWriter(out)
    skipped = []
    for ep, data in recordings(source, episodes):
        try:
            writer.add(ep, data)
        except SkipEpisode as e:
            skipped.append({"sha": ep["sha"], "reason": str(e)})
        bar.update()
    return {**writer.finish(), "skipped": skipped}


def _journal(args: argparse.Namespace) -> int:
    with progress_bar(unit="ev", disable=True if args.json else None) as bar:
        n = export_journal(args.data.resolve(), args.service, args.out, on_event=lambda _: bar.update())
    emit(args, {"service": args.service, "out": str(args.out), "events": n},
         f"exported {n} events of {args.service} to {args.out}")
    return 0
