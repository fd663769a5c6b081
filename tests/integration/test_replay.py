"""The event log as a tool: offline rebuild equals the live state; replay and record round-trip."""

import json
import subprocess
import sys
import time

from mcap.reader import make_reader

from bus import client, codec, keys
from bus.domain import Command
from bus.journal import read_events
from fleet.replay import Recorder, rebuild, replay
from fleet.testing import LocalSite, synthetic_recording
from services.fleet_gateway.domain import DOMAIN


def drive(site: LocalSite, alice, n: int) -> None:
    rid = site.gateway("request.create", {"policy": "teleop", "task": "t", "users": ["*"], "episodes": n + 1})[
        "request_id"]
    for i in range(n):
        c = client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})
        client.upload(alice, "alice", c["claim_id"], synthetic_recording("alice", c["claim_id"], rid, seed=i,
                                                                           start_goal_m=3.0 if i % 3 else 1.0))
    client.as_user(alice, "alice", "claim", {"request_id": rid, "robot": "r1"})


def test_offline_rebuild_equals_live_state_and_record_replay(site: LocalSite, tmp_path):
    alice = site.add_user("alice", "alice-password")
    rec = Recorder(site.admin(), tmp_path / "bus.mcap")
    time.sleep(0.5)
    drive(site, alice, 6)
    time.sleep(0.5)
    recorded = rec.close()

    journal = site.data / "gateway" / "journal"
    folded = rebuild("gateway", journal)  # while the gateway runs, read only
    g = DOMAIN
    for query in ("status", "stats", "request.list", "episodes", "user.list"):
        body = {"status": ""} if query == "request.list" else {}
        typed = g.service_commands[query].body.parse(body, query)
        offline = g.decide(folded.state, Command(query, "q", typed, None, 0)).result
        assert offline == site.gateway(query, body), query

    events = list(read_events(journal))
    assert [e.seq for e in events] == list(range(1, len(events) + 1))
    # The recorder heard every event published after it started, in order, as Foxglove-readable JSON.
    with open(tmp_path / "bus.mcap", "rb") as f:
        msgs = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages() if ch.topic == "/gateway"]
    assert len(msgs) == recorded >= 6 * 2 + 1
    assert [m["seq"] for m in msgs] == [e.seq for e in events[-len(msgs):]]
    assert all("bus_key" not in m["body"] for m in msgs)

    heard = []  # heard by another session, through the router and its ACL
    listener = site._open(site.site.bus("dashboard"))
    sub = listener.declare_subscriber("fleet/replay/ev/**", lambda s: heard.append(codec.unpack(s.payload.to_bytes())))
    time.sleep(0.5)
    stats = replay(site.admin(), events, speed=None)
    deadline = time.monotonic() + 5
    while len(heard) < len(events) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert stats.events == len(events) and [h["seq"] for h in heard] == [e.seq for e in events]
    assert heard[0]["type"] == "user.added" and "bus_key" not in heard[0]["body"]
    sub.undeclare()

    # The recorded pace, ten times faster: the replay takes about a tenth of the span.
    span = (events[-1].time_ns - events[0].time_ns) / 1e9
    assert replay(site.admin(), events, speed=10.0, prefix="fleet/replay2").seconds >= span / 10 * 0.9


def test_fleet_replay_state_cli(site: LocalSite):
    alice = site.add_user("alice", "alice-password")
    drive(site, alice, 2)
    out = subprocess.run([sys.executable, "-m", "fleet.cli", "replay", "state", "gateway", "--data", str(site.data),
                          "--json"], capture_output=True, text=True, timeout=60, check=True).stdout
    data = json.loads(out)
    assert data["seq"] == client.call(site.admin(), keys.journal("gateway"))["last_seq"]
    assert data["state"]["stats"]["alice"]["accepted"] == 1  # one of the two was too short a drive
    assert "bus_key" not in out and "password_hash" not in out
