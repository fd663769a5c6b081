"""The online loop across real processes: a site (`fleet up`), the learner (`python -m
services.learner.online`) and sim robots (`python -m robots.sim`). The learner opens a request, the
robots drive it, the learner learns their recordings and publishes a version, the robots run it;
a learner killed with SIGKILL and started again learns every accepted episode exactly once."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

from bus import client, keys
from bus.journal import Journal
from contracts.motors import MIN_EPISODES
from fleet.testing import LocalSite, dashboard_url, dashboard_view, site_trouble, wait_until
from services.learner.export import OnnxPolicy
from services.learner.offline import PRETRAINED, logged_transitions

POLICY = PRETRAINED / "policy.onnx"

PASSWORD = "alice-password"
# Small and fast: a version every 2 episodes, the wheel scale from 4, a short critic warm-up, 2 held-out
# worlds, always promoted.
LEARNER_ARGS = ("--publish-every", "2", "--calibration-episodes", "4", "--min-transitions", "50",
                "--critic-warmup", "10", "--eval-episodes", "2", "--promote", "always",
                "--updates-per-transition", "0.2")


def wait(pred, timeout=60.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.3)


class Process:
    def __init__(self, log: Path, *argv: str):
        self.log = log
        with open(log, "a") as f:
            self.proc = subprocess.Popen([sys.executable, "-m", *argv], stderr=f, stdout=f)

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(30)


def fleet_cli(*argv: str) -> str:
    return subprocess.run([sys.executable, "-m", "fleet.cli", *argv], capture_output=True, text=True, check=True,
                          timeout=120).stdout


def learner(data: Path) -> Process:
    return Process(data.parent / "learner.log", "services.learner.online", "--data", str(data), *LEARNER_ARGS)


def robots(data: Path, n: int = 2, *extra: str) -> Process:
    workers = data.parent / "workers.json"
    workers.write_text(json.dumps({"alice": PASSWORD}))
    return Process(data.parent / "robots.log", "robots.sim", "--data", str(data), "--workers", str(workers),
                   "--robots-per-user", str(n), "--max-duration", "15", *extra)


def status(site: LocalSite) -> dict | None:
    try:
        return client.call(site.admin(), keys.command("learner", "status"), timeout=3)
    except Exception:
        return None


def accepted(site: LocalSite) -> dict[str, dict]:
    return {e["sha"]: e for e in site.gateway("episodes", {}) if e["accepted"]}


def test_the_learner_learns_the_fleets_episodes_and_the_fleet_runs_its_versions(tmp_path):
    data = tmp_path / "site"
    with LocalSite(data) as site:
        site.add_user("alice", PASSWORD)
        ln, rb = learner(data), robots(data)
        try:
            # version 1: the shipped policy, which the learner publishes on an empty site, and a request for it
            st = wait(lambda: (s := status(site)) and s["request"] and s, what="the learner's first request")
            first = st["versions"][0]
            assert first["episodes"] == 0 and st["request"]["policy_version"] == first["version"]
            st = wait(lambda: (s := status(site)) and len(s["versions"]) >= 2 and s, timeout=120,
                      what="a fine-tuned version")
            v2 = st["versions"][1]
            assert v2["parent"] == st["versions"][0]["version"] and v2["episodes"] >= 2 and v2["promoted"]
            assert set(v2["figures"]) >= {"success_rate", "collision_rate", "spl", "goal_distance_m"}
            # A version every 2 episodes, each promoted: a robot may finish a claim only after the next promotion
            # has cancelled its request, so any version the learner trained will do.
            def trained() -> set[str]:
                return {v["version"] for v in (status(site) or st)["versions"][1:]}

            wait(lambda: any(e["policy_version"] in trained() for e in accepted(site).values()), timeout=120,
                 what="an accepted episode driven by the fine-tuned version")
            listed = {v["version"]: v for v in client.call(site.admin(), keys.command("registry", "list"), {})}
            assert listed[v2["version"]]["parent"] == v2["parent"]
        finally:
            rb.stop()
            ln.stop()
        assert "Traceback" not in (data.parent / "learner.log").read_text()


def test_a_learner_killed_mid_stream_learns_every_accepted_episode_exactly_once(tmp_path):
    data = tmp_path / "site"
    with LocalSite(data) as site:
        site.add_user("alice", PASSWORD)
        ln, rb = learner(data), robots(data, 2, "--max-episodes", "6")
        try:
            wait(lambda: (s := status(site)) and s["episodes"] >= 2, timeout=120, what="two episodes learned")
            ln.stop(signal.SIGKILL)
            assert rb.proc.wait(180) == 0  # the robots finish their episodes (and outboxes) meanwhile
            gateway = accepted(site)
            assert len(gateway) == 12
            ln = learner(data)
            st = wait(lambda: (s := status(site)) and s["episodes"] >= len(gateway) and s, timeout=90,
                      what="the restarted learner catching up")
            assert st["episodes"] == len(gateway)
            # The motors of those episodes (the fleet's: left at 80 %) give the fleet's wheel scale, and the
            # live version is published again with it.
            st = wait(lambda: (s := status(site)) and any(v["change"] == "recalibrated" for v in s["versions"]) and s,
                      timeout=60, what="the live version recalibrated")
            assert abs(st["wheel_ratio"] - 0.8) < 0.08, st["wheel_ratio"]
            (recal,) = [v for v in st["versions"] if v["change"] == "recalibrated"]
            assert recal["wheel_scale"][0] == 1.0 and abs(recal["wheel_scale"][1] - 0.8) < 0.08
            # The dashboard follows the learner too: each robot's motors, and how each version was made.
            def made(view: dict) -> dict[str, str | None]:
                return {p["version"]: p.get("change") for p in view["policies"]["versions"]}

            def measured(view: dict) -> int:
                return sum(r["measured"] for r in view["motors"]["robots"])

            # (events reach the dashboard a moment after the learner's status has them)
            seen: list[dict] = []

            def caught_up() -> dict | None:
                d = dashboard_view(dashboard_url(data))
                seen[:] = [d] if d else seen
                return d if d and measured(d) == st["wheel_ratio_episodes"] and made(d).get(recal["version"]) else None

            try:  # a deaf dashboard is restarted by its watchdog within ~20 s (bus.watchdog)
                view = wait(caught_up, timeout=90, what="the dashboard's motors and versions")
            except AssertionError as e:  # what each side had, for a failure that is rare
                last = seen[0] if seen else {}
                raise AssertionError(f"{e}; learner status {st}; dashboard motors {last.get('motors')}, "
                                     f"versions {last.get('policies')}, seq {last.get('seq')}; "
                                     f"the site's logs said:\n{site_trouble(data)}") from None
            motors = {r["id"]: r for r in view["motors"]["robots"]}
            assert set(motors) == {"alice/alice-r0", "alice/alice-r1"}
            assert all(abs(r["ratio"] - 0.8) < 0.1 and not r["check"] for r in motors.values()), motors  # one build
            # the fleet's ratio once MIN_EPISODES measured it (of 12 episodes, a few may not measure the motors)
            fleet = view["motors"]["fleet_ratio"]
            assert (fleet is None) if measured(view) < MIN_EPISODES else abs(fleet - 0.8) < 0.08, view["motors"]
            assert made(view)[recal["version"]] == "recalibrated"
            assert made(view)[st["versions"][0]["version"]] == "shipped"
        finally:
            rb.stop()
            ln.stop()
        events = [ev for ev in Journal(data / "learner" / "journal", "learner").read() if ev.type == "episode.learned"]
        learned = {ev.body["sha"]: ev.body["transitions"] for ev in events}
        n_learned = len(events)
        assert sorted(learned) == sorted(gateway) and n_learned == len(gateway)  # each once, none missing
    # Offline, from the logs on disk, the same episodes make the same transitions as online.
    spec = OnnxPolicy(POLICY).spec
    offline = {sha: len(t) for sha, t in logged_transitions(data, spec)}
    assert offline == {sha: n for sha, n in learned.items() if n}
    out = fleet_cli("learner", "offline", "--data", str(data), "--out", str(tmp_path / "offline"), "--updates", "20",
                    "--no-progress")
    assert json.loads(out)["episodes"] == len(offline) and (tmp_path / "offline" / "policy.onnx").exists()
    # The site's motors, offline: the fleet's ratio and each robot's, and a model calibrated with it.
    def motors(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "fleet.cli", "learner", "motors", "--data", str(data),
                               "--at-least", "4", *argv], capture_output=True, text=True, timeout=120)

    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    refused = motors("--calibrate", str(junk), "--out", str(tmp_path / "x.onnx"))
    assert refused.returncode != 0 and "cannot calibrate" in refused.stderr and not (tmp_path / "x.onnx").exists()
    done = motors("--json", "--calibrate", str(POLICY), "--out", str(tmp_path / "cal.onnx"))
    assert done.returncode == 0, done.stderr
    m = json.loads(done.stdout)
    assert m["episodes"] == 12 and set(m["robots"]) == {"alice-r0", "alice-r1"} and abs(m["ratio"] - 0.8) < 0.08
    assert OnnxPolicy(tmp_path / "cal.onnx").spec == spec and m["calibrated"] == str(tmp_path / "cal.onnx")


def test_a_learner_stopped_while_it_measures_a_version_ends_promptly(tmp_path):
    # on an empty site the learner first measures the shipped policy on its held-out worlds (1000: minutes)
    data = tmp_path / "site"
    with LocalSite(data) as site:
        ln = Process(data.parent / "learner.log", "services.learner.online", "--data", str(data),
                     "--eval-episodes", "1000")
        try:
            wait(lambda: site.online("learner"), what="the learner online")
            assert ln.proc.poll() is None and status(site)["versions"] == []  # still measuring
            ln.proc.send_signal(signal.SIGTERM)
            assert ln.proc.wait(8) == 0, (data.parent / "learner.log").read_text()
        finally:
            ln.stop(signal.SIGKILL)
        assert client.call(site.admin(), keys.command("registry", "list"), {"kind": "control"}, retry_s=10) == []


def test_a_learner_started_while_the_registry_hangs_waits_for_it_and_keeps_the_live_version(tmp_path):
    # A registry that does not answer is not an empty site: the learner must not publish the shipped
    # policy again (that would roll the fleet back), only wait and then follow the live version.
    data = tmp_path / "site"
    with LocalSite(data) as site:
        ln = learner(data)
        try:
            first = wait(lambda: (s := status(site)) and s["request"] and s, what="the first learner's request")
        finally:
            ln.stop()
        (live,) = first["versions"]
        registry = site.pids()["registry"]
        os.kill(registry, signal.SIGSTOP)
        try:
            ln = learner(data)
            log = data.parent / "learner.log"
            wait(lambda: any("the live control version" in line and "asking again" in line
                             for line in log.read_text().splitlines()), what="the learner to wait for the registry")
        finally:
            os.kill(registry, signal.SIGCONT)
        try:
            # both learners' starts done: each logs the live version it follows
            wait(lambda: len(re.findall(r"live \S+: held-out success", log.read_text())) == 2,
                 what="the second learner's start")
            st = status(site)
        finally:
            ln.stop()
        assert st["live"] == live["version"] and st["request"]["policy_version"] == live["version"], st
        listed = client.call(site.admin(), keys.command("registry", "list"), {"kind": "control"}, retry_s=10)
        assert [v["version"] for v in listed] == [live["version"]]
