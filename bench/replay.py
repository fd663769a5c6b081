"""The event log as a tool, measured: rebuilding state from a journal, and replaying it onto a bus.

    python bench/replay.py [--quick] [--events N] [--out bench/results/replay.json]

Writes a gateway journal of N events the way the gateway writes them (users, requests, claims,
renewals, uploads, expiries), then measures, medians over repeats:
- rebuild_events_per_s: `fleet replay state` offline (read the MCAP segments, fold the gateway state);
- replay_events_per_s: `fleet replay publish --max` onto a real router, counted by a subscriber in
  another session (reliable, blocking congestion control: every event arrives);
- raw_zenoh_puts_per_s: the same number of puts of the same sizes, the bus's own ceiling.
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import asdict
from pathlib import Path

import zenoh

from bus import codec
from bus.envelope import Event
from bus.journal import Journal, read_events
from fleet.benchmark import emit
from fleet.replay import rebuild, replay
from fleet.testing import LocalSite

USERS = 50


def write_journal(path: Path, n: int) -> None:
    """A gateway journal with the shape of a busy site: mostly claims, renewals and episodes."""
    j = Journal.open(path, "gateway")
    seq = 0
    t = 1_700_000_000_000_000_000

    def ev(type_: str, body: dict) -> Event:
        nonlocal seq, t
        seq += 1
        t += 1_000_000
        return Event("gateway", seq, type_, t, "gateway", f"c{seq}", body)

    batch = [ev("user.added", {"name": f"u{i}", "salt": "00", "password_hash": "h", "bus_key": "k"})
             for i in range(USERS)]
    batch.append(ev("request.created", {"request_id": "r", "policy": "teleop", "task": "bench", "users": ["*"],
                                        "episodes": n, "lease_s": 60.0, "expires_ns": t + 10**15}))
    k = 0
    while seq < n:
        user = f"u{k % USERS}"
        claim = f"{user}/claim-{k}"
        batch.append(ev("request.claimed", {"claim_id": claim, "request_id": "r", "user": user, "robot": "r1",
                                            "lease_until_ns": t + 60 * 10**9}))
        batch.append(ev("claim.renewed", {"claim_id": claim, "lease_until_ns": t + 120 * 10**9}))
        batch.append(ev("episode.accepted", {
            "sha": f"{k:064x}", "user": user, "robot": "r1", "request_id": "r", "claim_id": claim, "reason": "",
            "mode": "teleop", "policy_version": "", "stop_reason": "goal_reached", "duration_s": 12.5,
            "steps": 125, "size": 1 << 20}))
        k += 1
        if len(batch) >= 500:
            j.append(batch)
            batch = []
    j.append(batch)
    j.close()


def count_on(session: zenoh.Session, key: str, expected: int) -> tuple[threading.Event, list[int]]:
    got = [0]
    done = threading.Event()

    def hear(_: zenoh.Sample) -> None:
        got[0] += 1
        if got[0] >= expected:
            done.set()

    session.declare_subscriber(key, zenoh.handlers.Callback(hear, indirect=False))
    return done, got


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="a shorter run (under 60 s)")
    p.add_argument("--events", type=int, help="journal size (default 100,000; 30,000 with --quick)")
    p.add_argument("--out", type=Path, default=Path("bench/results/replay.json"))
    args = p.parse_args()
    n = args.events or (30_000 if args.quick else 100_000)
    repeats = 3 if args.quick else 5
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        journal = Path(tmp) / "journal"
        write_journal(journal, n)
        n = sum(1 for _ in read_events(journal))
        rebuild_rates = []
        for _ in range(repeats):
            t = time.perf_counter()
            folded = rebuild("gateway", journal)
            rebuild_rates.append(folded.seq / (time.perf_counter() - t))
        events = list(read_events(journal))
        payload_sizes = [len(codec.pack(asdict(e))) for e in events]

        replay_rates, raw_rates = [], []
        with LocalSite(Path(tmp) / "site") as site:
            sender, listener = site.admin(), site._open(site.site.bus("dashboard"))
            for r in range(repeats):
                done, got = count_on(listener, f"fleet/replay{r}/ev/**", len(events))
                time.sleep(0.3)
                t = time.perf_counter()
                replay(sender, events, speed=None, prefix=f"fleet/replay{r}")
                if not done.wait(120):
                    raise RuntimeError(f"only {got[0]} of {len(events)} replayed events arrived")
                replay_rates.append(len(events) / (time.perf_counter() - t))

                done, got = count_on(listener, f"fleet/raw{r}/x", len(events))
                time.sleep(0.3)
                blobs = [bytes(s) for s in payload_sizes]
                t = time.perf_counter()
                for b in blobs:
                    sender.put(f"fleet/raw{r}/x", b, congestion_control=zenoh.CongestionControl.BLOCK)
                if not done.wait(120):
                    raise RuntimeError(f"only {got[0]} of {len(events)} raw puts arrived")
                raw_rates.append(len(events) / (time.perf_counter() - t))
    med = statistics.median
    result = {
        "rebuild_events_per_s": round(med(rebuild_rates)),
        "replay_events_per_s": round(med(replay_rates)),
        "raw_zenoh_puts_per_s": round(med(raw_rates)),
        "replay_vs_raw_ratio": round(med(replay_rates) / med(raw_rates), 3),
        "events": n,
        "spread": {"rebuild_events_per_s": [round(x) for x in rebuild_rates],
                   "replay_events_per_s": [round(x) for x in replay_rates],
                   "raw_zenoh_puts_per_s": [round(x) for x in raw_rates]},
        "config": {"quick": args.quick, "repeats": repeats},
        "wall_s": round(time.perf_counter() - started, 1),
    }
    for k in ("rebuild_events_per_s", "replay_events_per_s", "raw_zenoh_puts_per_s"):
        print(f"{k:<24} {result[k]:>12,}")
    return emit(result, args.out)


if __name__ == "__main__":
    sys.exit(main())
