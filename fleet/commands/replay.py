"""`fleet replay state|publish` and `fleet record`: the event log as a tool."""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from bus.journal import read_events
from bus.progress import bar as progress_bar
from fleet.commands.common import add_data_arg, add_json_arg, admin_session, emit, needs_site
from fleet.replay import DOMAINS, Recorder, domain_of, rebuild, replay


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="rebuild a service's state from its journal, or replay its events")
    s = p.add_subparsers(dest="action", required=True)
    st = s.add_parser("state", help="rebuild a service's state offline and show it")
    pub = s.add_parser("publish", help="publish a journal's events on the bus, at the recorded pace or faster")
    for q in (st, pub):
        q.add_argument("service", choices=sorted(DOMAINS), help="the service whose journal to read")
        add_data_arg(q)
        q.add_argument("--journal", type=Path, help="a journal folder (default: <data>/<service>/journal)")
        q.add_argument("--until-seq", type=int, help="stop after this seq (default: the whole journal)")
    add_json_arg(st)
    st.set_defaults(func=_state)
    pub.add_argument("--speed", type=float, default=1.0, help="1 = the recorded pace, 10 = ten times faster")
    pub.add_argument("--max", action="store_true", help="as fast as the bus takes them")
    pub.add_argument("--prefix", help="publish under <prefix>/ev/... (default fleet/replay; never the live streams)")
    needs_site(pub)
    pub.set_defaults(func=_publish)

    rec = sub.add_parser("record", help="capture every event on the bus into one MCAP file (Foxglove opens it)")
    add_data_arg(rec)
    rec.add_argument("--out", type=Path, required=True, help="the MCAP file to write")
    rec.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    rec.add_argument("--prefix", default="fleet", help="record <prefix>/ev/**")
    needs_site(rec)
    rec.set_defaults(func=_record)


def _journal(args: argparse.Namespace) -> Path:
    """The journal folder to read; a missing one is a wrong --data or --journal, not an empty journal."""
    journal = args.journal or args.data.resolve() / args.service / "journal"
    if not journal.is_dir():
        raise SystemExit(f"no journal at {journal}; give the site's data folder (--data, $FLEET_DATA) or the "
                         "journal folder (--journal)")
    return journal


def _scrub(v: Any, secret: tuple[str, ...]) -> Any:
    if isinstance(v, dict):
        return {str(k): _scrub(x, secret) for k, x in v.items() if k not in secret}
    if isinstance(v, list | tuple):
        return [_scrub(x, secret) for x in v]
    return v


def _state(args: argparse.Namespace) -> int:
    t = time.perf_counter()
    folded = rebuild(args.service, _journal(args), args.until_seq)
    elapsed = time.perf_counter() - t
    state = _scrub(dataclasses.asdict(folded.state), domain_of(args.service).secret_fields)
    data = {"service": args.service, "seq": folded.seq, "seconds": round(elapsed, 3), "state": state}
    lines = [f"{args.service}: {folded.seq} events folded in {elapsed:.2f} s"]
    lines += [f"  {k:<12} {len(v) if isinstance(v, dict | list) else v}" for k, v in state.items()]
    emit(args, data, "\n".join(lines))
    return 0


def _publish(args: argparse.Namespace) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with admin_session(args) as s:  # the site first: "not running" before anything about its journal
        events = list(read_events(_journal(args), args.until_seq))
        with progress_bar(total=len(events), unit="ev") as bar:
            def counted():
                for ev in events:
                    yield ev
                    bar.update()
            stats = replay(s, counted(), None if args.max else args.speed, args.prefix, stop)
    print(f"replayed {stats.events} events in {stats.seconds:.2f} s")
    return 0


def _record(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with admin_session(args) as s:
        rec = Recorder(s, args.out, args.prefix)
        print(f"recording {args.prefix}/ev/** into {args.out}; Ctrl-C stops", file=sys.stderr, flush=True)
        stop.wait(args.duration)
        n = rec.close()
    print(json.dumps({"out": str(args.out), "events": n}))
    return 0
