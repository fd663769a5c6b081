"""A robot on a slow uplink: its uploads, and its watchdog's probes (bus.watchdog) behind them.

    python bench/slow_link.py [--quick] [--rate-mb-s 0.3] [--upload-mb 10] [--out bench/results/slow_link.json]

Starts a real site (`fleet up`) and puts a loopback proxy between a robot's session and the router
that passes `--rate-mb-s` MB/s each way. Measures:
- `uploads`: a recording of `--upload-mb` MB uploaded through it (the gateway's real `upload`),
  once with the sessions as this project opens them (`ours`: Zenoh's `wait_before_close` 60 s,
  bus.session.WAIT_BEFORE_CLOSE_US) and once with Zenoh's default (`zenoh_default`: 5 s), the
  baseline: ok or the error, and the seconds;
- `download`: `--upload-mb` MB fetched through it (as a robot fetches a model), our sessions and router;
- `idle_probe_ms_median`: a probe's round trip through the router, nothing else on the link;
- during our upload, `raw_probe_s`: each probe's time (TIMEOUT_S: timed out), as a watchdog that did
  not know of the upload would judge them, beside `watchdog_outcomes`, what `Watchdog.probe` said
  (`busy`: not judged, since the process had bulk data under way).
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import zenoh

from bus import client, keys
from bus.errors import FleetError
from bus.session import BusConfig
from bus.watchdog import TIMEOUT_S, Watchdog
from fleet.benchmark import emit
from fleet.testing import LocalSite, free_port, synthetic_recording

PASSWORD = "bench-password"


def throttling_proxy(listen: int, target: int, rate_b_s: float) -> None:
    """Loopback TCP proxy: `rate_b_s` bytes/s each way."""
    async def pipe(r: asyncio.StreamReader, w: asyncio.StreamWriter, rate: float | None) -> None:
        try:
            while data := await r.read(16384):
                w.write(data)
                await w.drain()
                if rate:
                    await asyncio.sleep(len(data) / rate)
        except ConnectionError:
            pass
        finally:
            w.close()

    async def handle(cr: asyncio.StreamReader, cw: asyncio.StreamWriter) -> None:
        rr, rw = await asyncio.open_connection("127.0.0.1", target)
        await asyncio.gather(pipe(cr, rw, rate_b_s), pipe(rr, cw, rate_b_s))

    async def serve() -> None:
        async with await asyncio.start_server(handle, "127.0.0.1", listen) as srv:
            await srv.serve_forever()

    asyncio.run(serve())


def open_robot(cfg: BusConfig, zenoh_default: bool) -> zenoh.Session:
    zc = cfg.zenoh_config()
    # A robot is another machine: on one, Zenoh would hand large payloads over in shared memory,
    # past the proxy.
    zc["transport"]["shared_memory"] = {"enabled": False}
    if zenoh_default:
        del zc["transport"]["link"]["tx"]
    return zenoh.open(zenoh.Config.from_json5(json.dumps(zc)))


def upload(site: LocalSite, session: zenoh.Session, mb: float) -> tuple[dict[str, Any], bytes]:
    rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["alice"], "episodes": 1,
                                          "lease_s": 600.0})["request_id"]
    claim = client.as_user(session, "alice", "claim", {"request_id": rid, "robot": "r1"})["claim_id"]
    steps = 20
    rec = synthetic_recording("alice", claim, rid, steps=steps, frame_bytes=int(mb * 1e6 / steps), seed=len(claim))
    t = time.monotonic()
    try:
        client.upload(session, "alice", claim, rec, timeout=120)
        out: dict[str, Any] = {"ok": True}
    except FleetError as e:
        out = {"ok": False, "error": str(e)[:160]}
    return {**out, "s": round(time.monotonic() - t, 1)}, rec


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a 6 MB upload, 20 idle probes")
    p.add_argument("--rate-mb-s", type=float, default=0.3)
    p.add_argument("--upload-mb", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=Path("bench/results/slow_link.json"))
    args = p.parse_args()
    mb, idle_n = (6.0, 20) if args.quick else (args.upload_mb, 100)
    with tempfile.TemporaryDirectory() as tmp, LocalSite(Path(tmp) / "site") as site:
        site.add_user("alice", PASSWORD)
        port = free_port()
        threading.Thread(target=throttling_proxy, args=(port, site.port, args.rate_mb_s * 1e6), daemon=True).start()
        cfg = site.user_config("alice", PASSWORD)
        cfg.endpoints = [f"tcp/127.0.0.1:{port}"]
        uploads: dict[str, Any] = {}
        baseline = open_robot(cfg, zenoh_default=True)
        uploads["zenoh_default"], _ = upload(site, baseline, mb)
        baseline.close()

        session = open_robot(cfg, zenoh_default=False)
        probe_key = keys.user("alice", "probe")
        dog = Watchdog(session, probe_key, print)
        idle = []
        for _ in range(idle_n):
            t = time.perf_counter()
            assert dog.probe() == "answered"
            idle.append((time.perf_counter() - t) * 1e3)
        sent: dict[str, Any] = {}

        def ours() -> None:
            sent["result"], sent["rec"] = upload(site, session, mb)

        sender = threading.Thread(target=ours)
        sender.start()
        raw: list[float] = []
        outcomes: Counter[str] = Counter()
        time.sleep(0.5)  # the claim made, the upload under way
        while sender.is_alive():
            t = time.monotonic()
            replies = list(session.get(probe_key, timeout=TIMEOUT_S))
            raw.append(round(time.monotonic() - t, 2) if not any(r.err for r in replies) else TIMEOUT_S)
            outcomes[dog.probe()] += 1
        sender.join()
        uploads["ours"] = sent["result"]
        blob = bytes(int(mb * 1e6))
        served = site.admin().declare_queryable(keys.user("alice", "bench-blob"), lambda q: q.reply(q.key_expr, blob))
        t = time.monotonic()
        try:
            got = client.fetch(session, keys.user("alice", "bench-blob"), timeout=120)
            download: dict[str, Any] = {"ok": got == blob}
        except FleetError as e:
            download = {"ok": False, "error": str(e)[:160]}
        download["s"] = round(time.monotonic() - t, 1)
        served.undeclare()
        session.close()
    result = {"rate_mb_s": args.rate_mb_s, "upload_mb": round(len(sent["rec"]) / 1e6, 2), "uploads": uploads,
              "download_mb": round(mb, 2), "download": download,
              "idle_probe_ms_median": round(statistics.median(idle), 3), "raw_probe_s": raw,
              "raw_probe_timeouts_in_a_row": max_run(raw, TIMEOUT_S), "watchdog_outcomes": dict(outcomes)}
    return emit(result, args.out)


def max_run(times: list[float], limit: float) -> int:
    best = run = 0
    for t in times:
        run = run + 1 if t >= limit else 0
        best = max(best, run)
    return best


if __name__ == "__main__":
    sys.exit(main())
