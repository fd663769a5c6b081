"""Gateway throughput beside raw Zenoh, on this machine, in one run.

    python bench/gateway.py [--quick] [--out bench/results/gateway.json]

Starts a real site (`fleet up`: router + gateway processes) in a temporary folder and measures:
- commands_per_s: journaled write commands (claim renewals: decide, fsync'd group commit, publish,
  reply) from one client process keeping `--window` commands in flight;
- raw_zenoh_gets_per_s: the same client against a bare queryable (another process on the same
  router) that replies at once: the ceiling the bus itself gives;
- upload_mb_per_s_1mb / _20mb: recordings uploaded by `--uploaders` robots at once (inspect, sha256,
  durable blob, event, reply), aggregate MB/s, median over rounds; `_sequential`: one at a time;
- replay_events_per_s: the gateway's journal read and folded into its state, offline.
Figures are medians over repeats; the last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from bus import client, codec, keys
from bus.domain import fold
from bus.journal import Journal
from bus.session import open_session
from bus.site import Site
from fleet.benchmark import emit
from fleet.testing import LocalSite, synthetic_recording
from services.fleet_gateway.domain import DOMAIN

ECHO_KEY = "fleet/bench/echo"


def pipelined(session: zenoh.Session, key: str, payloads: list[bytes], window: int) -> float:
    """Sends the gets keeping `window` in flight; returns completed gets per second."""
    slots = threading.Semaphore(window)
    done = threading.Event()
    left = [len(payloads)]
    ok = [0]
    lock = threading.Lock()

    def on_reply(reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            with lock:
                ok[0] += 1

    def on_done() -> None:
        slots.release()
        with lock:
            left[0] -= 1
            if left[0] == 0:
                done.set()

    start = time.perf_counter()
    for p in payloads:
        slots.acquire()
        # indirect=False: the trivial callbacks run on Zenoh's thread instead of a Python one.
        session.get(key, zenoh.handlers.Callback(on_reply, on_done, indirect=False), payload=p, timeout=30)
    done.wait(120)
    elapsed = time.perf_counter() - start
    if ok[0] != len(payloads):
        raise RuntimeError(f"only {ok[0]} of {len(payloads)} gets to {key} were answered ok")
    return len(payloads) / elapsed


def echo_server(data: Path) -> None:
    """The raw baseline: a queryable that answers every get with its own payload."""
    session = open_session(Site(data).bus("registry"))
    q = session.declare_queryable(ECHO_KEY, lambda query: query.reply(query.key_expr, query.payload or b""))
    print("ready", flush=True)
    sys.stdin.read()  # until the benchmark closes our stdin
    q.undeclare()
    session.close()


def measure(quick: bool, window: int, uploaders: int) -> dict:
    repeats = 3 if quick else 5
    n_cmd = 2000 if quick else 10000
    with tempfile.TemporaryDirectory() as tmp, LocalSite(Path(tmp) / "site") as site:
        alice = site.add_user("alice", "alice-password")
        rid = site.gateway("request.create", {"policy": "teleop", "task": "bench", "users": ["alice"],
                                              "episodes": 100_000})["request_id"]
        claim = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})

        echo = subprocess.Popen([sys.executable, __file__, "--echo-server", str(site.data)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert echo.stdout and echo.stdout.readline().strip() == "ready"
        time.sleep(0.5)

        def renewals(tag: str) -> list[bytes]:
            return [codec.pack({"command_id": f"{tag}-{i}", "body": {"claim_id": claim["claim_id"]}})
                    for i in range(n_cmd)]

        cmd_rates, raw_rates = [], []
        for r in range(repeats):  # interleaved, so that both see the same machine load
            raw_rates.append(pipelined(site.admin(), ECHO_KEY, renewals(f"raw{r}"), window))
            cmd_rates.append(pipelined(alice, keys.user_command("alice", "renew"), renewals(f"cmd{r}"), window))
        echo.stdin.close()  # type: ignore[union-attr]
        echo.wait(10)

        # Uploads: robots upload at the same time, so `--uploaders` of them keep one upload each in
        # flight; the figure is the aggregate MB/s over a round. Sequential MB/s is reported beside it.
        upload: dict[int, list[float]] = {}
        sequential: dict[int, list[float]] = {}
        seed = [0]

        def recording(size_mb: int) -> tuple[str, bytes]:
            seed[0] += 1
            c = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
            steps = 20
            return c["claim_id"], synthetic_recording("alice", c["claim_id"], rid, steps=steps, seed=seed[0],
                                                      frame_bytes=int(size_mb * (1 << 20) / steps * 0.75))

        def send(claim_id: str, rec: bytes) -> None:
            assert client.upload(alice, "alice", claim_id, rec, timeout=60)["accepted"]

        for size_mb, rounds in ((1, 5 if quick else 10), (20, 2 if quick else 4)):
            upload[size_mb], sequential[size_mb] = [], []
            for _ in range(rounds):
                recs = [recording(size_mb) for _ in range(uploaders)]
                t = time.perf_counter()
                threads = [threading.Thread(target=send, args=r) for r in recs]
                for th in threads:
                    th.start()
                for th in threads:
                    th.join()
                upload[size_mb].append(sum(len(r) for _, r in recs) / (1 << 20) / (time.perf_counter() - t))
                claim_id, rec = recording(size_mb)
                t = time.perf_counter()
                send(claim_id, rec)
                sequential[size_mb].append(len(rec) / (1 << 20) / (time.perf_counter() - t))
        # Offline replay of a copy of the journal this run wrote (the live one stays the gateway's).
        copy = Path(tmp) / "journal-copy"
        shutil.copytree(site.data / "gateway" / "journal", copy)
        replay_rates = []
        for _ in range(repeats):
            t = time.perf_counter()
            jr = Journal.open(copy, "gateway")
            f = fold(DOMAIN, jr.read())
            replay_rates.append(f.seq / (time.perf_counter() - t))
        replayed = f.seq
    med = statistics.median
    return {
        "commands_per_s": round(med(cmd_rates)),
        "raw_zenoh_gets_per_s": round(med(raw_rates)),
        "commands_vs_raw_ratio": round(med(cmd_rates) / med(raw_rates), 3),
        "upload_mb_per_s_1mb": round(med(upload[1]), 1),
        "upload_mb_per_s_20mb": round(med(upload[20]), 1),
        "upload_mb_per_s_1mb_sequential": round(med(sequential[1]), 1),
        "upload_mb_per_s_20mb_sequential": round(med(sequential[20]), 1),
        "replay_events_per_s": round(med(replay_rates)),
        "replayed_events": replayed,
        "spread": {"commands_per_s": [round(x) for x in cmd_rates],
                   "raw_zenoh_gets_per_s": [round(x) for x in raw_rates],
                   "upload_mb_per_s_1mb": [round(x, 1) for x in upload[1]],
                   "upload_mb_per_s_20mb": [round(x, 1) for x in upload[20]],
                   "replay_events_per_s": [round(x) for x in replay_rates]},
        "config": {"quick": quick, "window": window, "commands_per_repeat": n_cmd, "repeats": repeats,
                   "uploaders": uploaders},
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a shorter run (under 60 s)")
    p.add_argument("--window", type=int, default=64, help="commands in flight")
    p.add_argument("--uploaders", type=int, default=4, help="uploads in flight at once")
    p.add_argument("--out", type=Path, default=Path("bench/results/gateway.json"))
    p.add_argument("--echo-server", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.echo_server:
        echo_server(args.echo_server)
        return 0
    started = time.perf_counter()
    result = measure(args.quick, args.window, args.uploaders)
    result["wall_s"] = round(time.perf_counter() - started, 1)
    targets = {"commands_per_s": 2000, "upload_mb_per_s_1mb": 100, "upload_mb_per_s_20mb": 100,
               "replay_events_per_s": 100_000}
    for k, target in targets.items():
        print(f"{k:<32} {result[k]:>12,}   target {target:,}  {'ok' if result[k] >= target else 'MISSED'}")
    print(f"{'raw_zenoh_gets_per_s':<32} {result['raw_zenoh_gets_per_s']:>12,}   (same client, bare queryable)")
    for k in ("upload_mb_per_s_1mb_sequential", "upload_mb_per_s_20mb_sequential"):
        print(f"{k:<32} {result[k]:>12,}   (one upload at a time)")
    return emit(result, args.out)


if __name__ == "__main__":
    sys.exit(main())
