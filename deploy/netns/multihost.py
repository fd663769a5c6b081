#!/usr/bin/env python3
"""Several hosts on one machine: Linux network namespaces joined by veth pairs, a router per site.

    fleet-site-a-<tag>   10.200.1.1   router A (the site's: TLS + mTLS + user/password + ACL),
          |                           the gateway and the registry ("the services' host")
          | veth "trunk" 10.200.1.0/24
    fleet-site-b-<tag>   10.200.1.2, 10.200.2.1   router B, which dials router A
          | veth "robots" 10.200.2.0/24
    fleet-robots-<tag>   10.200.2.2   a robot (user alice, robot r1's own certificate) via router B

The loop across the hosts: the operator publishes policy control-v1 (live) with `fleet policy
publish` and asks for recordings with it (`fleet requests create`); the robot hears the live
version on the public policy keys, fetches the model by hash through both routers, and for each
episode claims a slot, runs the model, records (a synthetic drive in policy mode, tagged with the
version) and uploads. While it runs, one link is cut (`ip link set ... down` inside a namespace)
for --cut-s seconds and restored: by default (--cut-when answer) once the gateway has stored the
upload of episode --cut-after and before its answer is back, the moment a retry could make a
second episode. After the cut the operator publishes control-v2 and a second request for it: the
robot switches to it (it heard the promotion live) and records the rest with it.

--loop learner is the whole loop: the online learner (python -m services.learner.online, small settings)
runs on site A beside the gateway and the registry; it publishes the shipped policy on the empty site and
opens a request for it; python -m robots.sim drives it in policy mode on the robots' host, over TLS with
the robot's certificate (--bus-config, a robot host holding only the three files and the bus config) via
router B; the learner learns the recordings, publishes and promotes versions and opens a request for
each; the robots run them. The link is cut while they drive; the robots finish (SIGUSR1) once an
accepted episode ran a trained version and one was accepted after the cut.

Every command is retried with its own command_id, and the gateway answers a repeat with its first
answer. At the end the episodes the robot saw accepted are compared with the gateway's: none may
be missing, none may be there twice, and each request must be exactly filled. docs/deploy.md has
the details and measured figures.

Addresses exist only inside the namespaces (nothing is added to the host's own network), and every
listener binds to a namespace address or loopback (checked with `ss`). Teardown: on a normal end,
Ctrl-C or SIGTERM, run's `finally`; on SIGKILL of the run, its guard (a process of its own that
waits on the run's pidfd) kills what runs in the namespaces and deletes them. A later run also
deletes namespaces of runs whose owner is gone. Needs root and `ip netns`.

    python deploy/netns/multihost.py run --cut-s 20 --json     # the issue's check
    python deploy/netns/multihost.py run --cut-s 20 --link robots --json
    python deploy/netns/multihost.py run --loop learner --cut-s 20 --json    # the whole loop: learner, sim robots
    python deploy/netns/multihost.py run --cut-s 6 --lease-ms 3000 --episodes 5 --cut-after 2 --json  # tests/deploy
    python deploy/netns/multihost.py clean                     # delete namespaces left by dead runs
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import ipaddress
import json
import os
import re
import secrets
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))  # run as a script from a checkout: `fleet` is the repository's

from bus import client, codec, keys, policies  # noqa: E402
from bus.certs import CertStore  # noqa: E402
from bus.errors import FleetError  # noqa: E402
from bus.journal import Journal  # noqa: E402
from bus.session import BusConfig, TlsConfig, bus_key, open_session  # noqa: E402
from bus.site import Site  # noqa: E402
from fleet.testing import synthetic_recording, tiny_policy_onnx  # noqa: E402

USER, PASSWORD, ROBOT = "alice", "alice-password", "r1"
PORT = 7447
A_TRUNK, B_TRUNK, B_ROBOTS, R_ROBOTS = "10.200.1.1", "10.200.1.2", "10.200.2.1", "10.200.2.2"
ALLOWED_NETS = [ipaddress.ip_network("10.200.0.0/16"), ipaddress.ip_network("127.0.0.0/8"),
                ipaddress.ip_network("::1/128")]
STATE_DIR = Path("/run/fleet-netns")  # <tag>.json: the owner pid of each run's namespaces
NS_RE = re.compile(r"^fleet-(site-a|site-b|robots)-([0-9a-f]{4,16})$")
TRANSIENT = ("unavailable", "bus")
# --loop learner: the online learner's small settings (tests/integration/test_online_learner.py's): a version
# every 2 learned episodes, a short critic warm-up, 2 held-out worlds, always promoted.
LEARNER_ARGS = ("--publish-every", "2", "--min-transitions", "50", "--critic-warmup", "10", "--eval-episodes", "2",
                "--promote", "always", "--updates-per-transition", "0.2")


class NetnsError(RuntimeError):
    pass


def cut_link(cutter: subprocess.Popen, dev: str, frozen_pid: int = 0) -> int:
    """Takes `dev` down through `cutter` (an `ip -n NS -batch -` process) and returns when (time_ns);
    a gateway frozen with SIGSTOP for the cut (`frozen_pid`) is let go again, also on failure."""
    try:
        assert cutter.stdin is not None
        cutter.stdin.write(f"link set dev {dev} down\n")
        cutter.stdin.flush()
        cutter.stdin.close()
        cutter.wait()
        return time.time_ns()
    finally:
        if frozen_pid:
            os.kill(frozen_pid, signal.SIGCONT)

def sh(*argv: str, check: bool = True, **kw: Any) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(argv, capture_output=True, text=True, **kw)
    if check and proc.returncode != 0:
        raise NetnsError(f"{' '.join(argv)} failed ({proc.returncode}): {proc.stderr.strip() or proc.stdout.strip()}")
    return proc


def netns_unavailable() -> str | None:
    """Why this machine cannot run it, or None."""
    if os.geteuid() != 0:
        return "needs root (network namespaces)"
    if shutil.which("ip") is None:
        return "needs iproute2 (`ip`)"
    if shutil.which("ss") is None:
        return "needs `ss` (iproute2)"
    probe = f"fleet-probe-{secrets.token_hex(3)}"
    made = sh("ip", "netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` does not work here: {made.stderr.strip()}"
    sh("ip", "netns", "del", probe, check=False)
    return None


# --- namespaces, and their teardown --------------------------------------------------------------


def namespaces_of(tag: str) -> list[str]:
    return [f"fleet-{n}-{tag}" for n in ("site-a", "site-b", "robots")]


def existing_namespaces() -> list[str]:
    out = sh("ip", "netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def teardown(tag: str, workdir: Path | None = None) -> None:
    """Kills whatever still runs in the tag's namespaces and deletes them (idempotent)."""
    names = [ns for ns in namespaces_of(tag) if ns in existing_namespaces()]
    for sig in (signal.SIGTERM, signal.SIGKILL):
        pids = [int(p) for ns in names for p in sh("ip", "netns", "pids", ns, check=False).stdout.split()]
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.monotonic() + 5
        while pids and time.monotonic() < deadline and any(_alive(p) for p in pids):
            time.sleep(0.1)
    for ns in names:  # deleting a namespace deletes its veth ends, and so their peers
        sh("ip", "netns", "del", ns, check=False)
    with contextlib.suppress(FileNotFoundError):
        (STATE_DIR / f"{tag}.json").unlink()
    if workdir is not None:
        shutil.rmtree(workdir, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie is as good as gone (its parent, killed, may not reap it soon).
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    return False


def reap_stale() -> list[str]:
    """Deletes the namespaces of runs whose owner is gone; returns the tags it cleaned."""
    tags = sorted({m.group(2) for ns in existing_namespaces() if (m := NS_RE.match(ns))})
    cleaned = []
    for tag in tags:
        try:
            owner = json.loads((STATE_DIR / f"{tag}.json").read_text())
        except (FileNotFoundError, ValueError):
            owner = None  # no owner at all: a run killed before it wrote one, or from an older version
        if owner and _alive(int(owner["pid"])) and owner.get("started") == _start_time(int(owner["pid"])):
            continue
        teardown(tag, Path(owner["workdir"]) if owner and not owner.get("keep") else None)
        cleaned.append(tag)
    return cleaned


def _start_time(pid: int) -> str | None:
    """The kernel's start time of a process: a pid and this identify it (pids are reused)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def start_guard(tag: str, workdir: Path, keep: bool) -> subprocess.Popen[bytes]:
    """A process of its own (its own session: a kill of the run's group spares it) that tears the
    namespaces down once the run is gone, however it went (SIGKILL included)."""
    STATE_DIR.mkdir(parents=True, exist_ok=True)
    (STATE_DIR / f"{tag}.json").write_text(json.dumps({"pid": os.getpid(), "started": _start_time(os.getpid()),
                                                       "workdir": str(workdir), "keep": keep}))
    argv = [sys.executable, str(Path(__file__).resolve()), "guard", "--tag", tag, "--owner", str(os.getpid()),
            "--workdir", str(workdir)] + (["--keep"] if keep else [])
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, env={**os.environ, "PYTHONPATH": str(REPO)})


def guard(args: argparse.Namespace) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in the terminal is for the run, which cleans up itself
    try:
        fd = os.pidfd_open(args.owner)
    except ProcessLookupError:
        fd = None
    if fd is not None:
        select.select([fd], [], [])  # readable once the owner has exited
        os.close(fd)
    teardown(args.tag, None if args.keep else Path(args.workdir))
    return 0


@dataclass
class Topology:
    tag: str
    links: dict[str, tuple[str, str]] = field(default_factory=dict)  # name -> (namespace, interface) of one end

    @property
    def namespaces(self) -> list[str]:
        return namespaces_of(self.tag)

    @property
    def site_a(self) -> str:
        return self.namespaces[0]

    @property
    def site_b(self) -> str:
        return self.namespaces[1]

    @property
    def robots(self) -> str:
        return self.namespaces[2]

    def up(self) -> None:
        for ns in self.namespaces:
            sh("ip", "netns", "add", ns)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        # Each veth is made with both ends already inside their namespaces: the host never holds one.
        self._veth("trunk", (self.site_a, f"ta{self.tag}", A_TRUNK), (self.site_b, f"tb{self.tag}", B_TRUNK))
        self._veth("robots", (self.site_b, f"rb{self.tag}", B_ROBOTS), (self.robots, f"rr{self.tag}", R_ROBOTS))

    def _veth(self, name: str, a: tuple[str, str, str], b: tuple[str, str, str]) -> None:
        sh("ip", "link", "add", a[1], "netns", a[0], "type", "veth", "peer", "name", b[1], "netns", b[0])
        for ns, dev, addr in (a, b):
            sh("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            sh("ip", "-n", ns, "link", "set", dev, "up")
        self.links[name] = (a[0], a[1])

    def set_link(self, name: str, up: bool) -> None:
        ns, dev = self.links[name]
        sh("ip", "-n", ns, "link", "set", dev, "up" if up else "down")

    def listening(self) -> dict[str, list[str]]:
        """The local addresses of the listening TCP sockets in each namespace."""
        out: dict[str, list[str]] = {}
        for ns in self.namespaces:
            lines = sh("ip", "netns", "exec", ns, "ss", "-Hltn").stdout.splitlines()
            out[ns] = [line.split()[3] for line in lines if line.strip()]
        return out


class Processes:
    """Processes started inside namespaces, each with its log; stopped with SIGTERM, then SIGKILL."""

    def __init__(self, logs: Path):
        self.logs = logs
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, ns: str, *argv: str) -> subprocess.Popen[bytes]:
        self.logs.mkdir(parents=True, exist_ok=True)
        with open(self.logs / f"{name}.log", "ab") as log:
            proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *argv], stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=REPO,
                                    env={**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"},
                                    start_new_session=True)
        self.procs[name] = proc
        return proc

    def check(self) -> None:
        for name, p in self.procs.items():
            if p.poll() is not None and name != "worker":
                raise NetnsError(f"{name} died ({p.returncode}); its log: {self.logs / f'{name}.log'}")
            if name == "worker" and p.poll() not in (None, 0):
                raise NetnsError(f"the worker failed ({p.returncode}); its log: {self.logs / 'worker.log'}")

    def stop_all(self) -> None:
        for p in reversed(list(self.procs.values())):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def fleet_cli(ns: str, data: Path, *argv: str, stdin: str | None = None) -> Any:
    """An operator command run inside a namespace (the site's network is reachable only from there)."""
    proc = sh("ip", "netns", "exec", ns, sys.executable, "-m", "fleet.cli", *argv, "--data", str(data), "--json",
              input=stdin, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, check=False)
    if proc.returncode != 0:
        raise NetnsError(f"fleet {' '.join(argv)} in {ns}: {proc.stderr.strip() or proc.stdout.strip()}")
    return json.loads(proc.stdout)


def wait_for(what: str, probe: Any, timeout: float, procs: Processes) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        procs.check()
        with contextlib.suppress(NetnsError):
            got = probe()
            if got:
                return got
        if time.monotonic() > deadline:
            raise NetnsError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.3)


def _done(path: Path) -> list[dict[str, Any]]:
    return [d for d in read_progress(path) if "i" in d]


def read_progress(path: Path) -> list[dict[str, Any]]:
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except FileNotFoundError:
        return []


def publish_policy(ns: str, data: Path, work: Path, scale: float, parent: str = "") -> dict[str, Any]:
    """`fleet policy publish --promote` of a small ONNX policy, as the operator (or the learner) would."""
    model, spec = tiny_policy_onnx(scale=scale)
    onnx, spec_path = work / f"policy-{scale:g}.onnx", work / "spec.json"
    onnx.write_bytes(model)
    spec_path.write_text(json.dumps(spec))
    return fleet_cli(ns, data, "policy", "publish", str(onnx), "--spec", str(spec_path), "--promote",
                     *(["--parent", parent] if parent else []), "--note", f"tanh({scale:g} obs)")


@dataclass
class Result:
    link: str
    cut_s: float
    episodes: int
    cut_when: str = ""
    uploaded: int = 0  # episodes the robot saw accepted
    accepted_at_gateway: int = 0
    lost: int = 0  # accepted by the robot's account, missing at the gateway
    duplicated: int = 0  # at the gateway more than once, or there without the robot's upload
    retries: int = 0  # command sends beyond the first, over the whole run
    done_during_cut: int = 0
    # --cut-when upload: how often the robot sent the upload that the cut hit (> 1: the recording or its
    # answer was lost with the link, and the retry with the same command_id got the first answer)
    cut_upload_sends: int = 0
    # when the gateway decided that upload: "during the cut" with sends > 1 is an answer lost with the
    # link, the retry answered from the first answer (no second episode)
    cut_upload_decided: str = ""
    cut_answer_lost: bool = False
    stalled_s: float = 0.0  # the longest wait of one episode (the cut shows here)
    requests_filled: dict[str, str] = field(default_factory=dict)  # request -> "filled/asked"
    policies: dict[str, int] = field(default_factory=dict)  # policy version -> episodes recorded with it
    heard_live: list[str] = field(default_factory=list)  # promotions the robot heard in real time
    loop: str = "operator"  # operator: the operator publishes the versions; learner: the online learner does
    rejected: int = 0  # --loop learner: recordings the gateway rejected (episode.rejected, with its reason)
    trained: list[str] = field(default_factory=list)  # --loop learner: the versions the learner trained
    trained_episodes: int = 0  # accepted episodes that ran a version the learner trained
    learned_once: bool = False  # the learner learned each accepted episode exactly once
    refused: int = 0  # --loop learner: recordings the gateway refused (in the robots' outbox/failed; counted lost)
    refusals: list[str] = field(default_factory=list)  # their errors
    listening: dict[str, list[str]] = field(default_factory=dict)
    stray_listeners: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    failed: list[str] = field(default_factory=list)  # the checks that did not hold
    ok: bool = False

    def judged(self, checks: dict[str, bool]) -> Result:
        """This result with its verdict: the checks (what -> whether it held) that failed, ok when none did."""
        self.failed = [what for what, good in checks.items() if not good]
        self.ok = not self.failed
        return self


def run(args: argparse.Namespace) -> Result:
    why = netns_unavailable()
    if why:
        raise NetnsError(why)
    reap_stale()
    t0 = time.monotonic()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="fleet-netns-"))
    data, logs = work / "site", work / "logs"
    topo = Topology(args.tag or secrets.token_hex(3))
    if any(ns in existing_namespaces() for ns in topo.namespaces):
        raise NetnsError(f"namespaces of tag {topo.tag} exist already")
    guard_proc = start_guard(topo.tag, work, args.keep)
    procs = Processes(logs)
    result = Result(args.link, args.cut_s, args.episodes)
    try:
        topo.up()
        site = Site(data)
        site.init(PORT, A_TRUNK, tls=True)
        store = CertStore(data)
        store.ensure_site(hosts=[A_TRUNK], dns=[])
        store.issue("router", "site-b", hosts=[B_TRUNK, B_ROBOTS])  # router B's own certificate and key
        store.issue("robot", ROBOT)
        endpoint_a, endpoint_b = f"tls/{A_TRUNK}:{PORT}", f"tls/{B_ROBOTS}:{PORT}"
        lease = ["--lease-ms", str(args.lease_ms)] if args.lease_ms else []
        procs.start("router-a", topo.site_a, "-m", "fleet.router", "--data", str(data), *lease)
        procs.start("gateway", topo.site_a, "-m", "services.fleet_gateway", "--data", str(data))
        procs.start("registry", topo.site_a, "-m", "services.registry", "--data", str(data))
        procs.start("router-b", topo.site_b, "-m", "fleet.router", "--data", str(data), "--name", "site-b",
                    "--listen", endpoint_b, "--connect", endpoint_a, *lease)
        if args.loop == "learner":
            procs.start("learner", topo.site_a, "-m", "services.learner.online", "--data", str(data), *LEARNER_ARGS)
        wait_for("the gateway and the registry", lambda: {"gateway", "registry"} <= set(
            fleet_cli(topo.site_a, data, "status").get("services", [])), 60, procs)
        fleet_cli(topo.site_a, data, "users", "add", USER, "--password-stdin", stdin=PASSWORD + "\n")
        if args.loop == "learner":
            return run_learner(args, topo, procs, data, work, endpoint_b, result)
        if args.robot == "sim":
            return run_sim(args, topo, procs, data, work, endpoint_b, result)
        v1 = publish_policy(topo.site_a, data, work, 0.5)
        first = max(args.cut_after + 1, args.episodes // 2)  # episodes with v1; the cut falls among them
        r1 = fleet_cli(topo.site_a, data, "requests", "create", "--task", "drive to the goal", "--users", USER,
                       "--episodes", str(first), "--lease-s", "600", "--policy", v1["version"])
        progress = work / "worker.jsonl"
        procs.start("worker", topo.robots, str(Path(__file__).resolve()), "worker", "--data", str(data),
                    "--endpoint", endpoint_b, "--episodes", str(args.episodes),
                    "--interval-s", str(args.interval_s), "--out", str(progress),
                    "--big-at", str(args.cut_after if args.cut_when == "upload" else -1))
        result.cut_when = args.cut_when
        wait_for(f"{args.cut_after} episodes before the cut", lambda: len(_done(progress)) >= args.cut_after,
                 90, procs)
        ns, dev = topo.links[args.link]
        gateway_pid = 0
        # Ready before the moment comes: `ip -batch -` runs each line as it arrives (no process start then).
        cutter = subprocess.Popen(["ip", "-n", ns, "-batch", "-"], stdin=subprocess.PIPE, text=True)
        if args.cut_when in ("upload", "answer"):
            # The robot marks the upload of episode `cut_after` just before it sends it.
            deadline = time.monotonic() + 60
            while not (marks := [d for d in read_progress(progress) if d.get("uploading") == args.cut_after]):
                procs.check()
                if time.monotonic() > deadline:
                    raise NetnsError("the robot never started the upload to cut")
                time.sleep(0.002)
            if args.cut_when == "answer":
                # The gateway stores the recording (fsync) just before it decides, journals and answers:
                # cut once it is there, so that the answer is lost with the link.
                blob = data / "gateway" / "blobs" / marks[0]["sha"][:2] / marks[0]["sha"]
                while not blob.exists():
                    if time.monotonic() > deadline:
                        raise NetnsError("the upload to cut never reached the gateway")
                    time.sleep(0.0005)
                # Hold the gateway for the moment the link takes to go down (a few ms): its answer then
                # leaves into the cut link, instead of racing the cut.
                gateway_pid = procs.procs["gateway"].pid  # `ip netns exec` execs python: the same pid
                os.kill(gateway_pid, signal.SIGSTOP)
        before = len(_done(progress))
        cut_down_ns = cut_link(cutter, dev, gateway_pid)
        print(f"netns: link {args.link} down for {args.cut_s:g} s after {before} episodes", file=sys.stderr)
        time.sleep(args.cut_s)
        result.done_during_cut = len(_done(progress)) - before
        cut_up_ns = time.time_ns()
        topo.set_link(args.link, up=True)
        print("netns: link restored", file=sys.stderr)
        # The next policy goes out after the cut, once the robot has done an episode since (so the
        # links are healed, routes and subscriptions redeclared): it must hear of it live.
        wait_for("an episode after the cut", lambda: len(_done(progress)) > args.cut_after, 120, procs)
        # An announcement is a put: it reaches the subscribers the publishing router knows of at that moment. On
        # a loaded machine the healed link's routers may still be re-exchanging their declarations after the
        # first episode goes through (seen in a full test run beside a training job): give them one lease.
        time.sleep(args.lease_ms / 1000)
        v2 = publish_policy(topo.site_a, data, work, 2.0, parent=v1["version"])
        r2 = fleet_cli(topo.site_a, data, "requests", "create", "--task", "drive to the goal", "--users", USER,
                       "--episodes", str(args.episodes - first), "--lease-s", "600", "--policy", v2["version"])
        worker = procs.procs["worker"]
        try:
            worker.wait(args.cut_s + 120)
        except subprocess.TimeoutExpired:
            raise NetnsError(f"the robot did not finish; its log: {logs / 'worker.log'}") from None
        if worker.returncode != 0:
            raise NetnsError(f"the robot failed ({worker.returncode}); its log: {logs / 'worker.log'}")
        done = _done(progress)
        heard = [d for d in read_progress(progress) if "heard" in d]
        audit = json.loads(sh("ip", "netns", "exec", topo.site_a, sys.executable, "-m", "fleet.cli", "requests",
                              "list", "--data", str(data), "--json", cwd=REPO,
                              env={**os.environ, "PYTHONPATH": str(REPO)}).stdout)
        episodes = fleet_episodes(topo.site_a, data)
        mine = [d["sha"] for d in done]
        theirs = [e["sha"] for e in episodes if e["user"] == USER and e.get("accepted", True)]
        result.uploaded = len(set(mine))
        result.accepted_at_gateway = len(theirs)
        result.lost = len(set(mine) - set(theirs))
        result.duplicated = (len(theirs) - len(set(theirs))) + len(set(theirs) - set(mine)) + (
            len(mine) - len(set(mine)))
        # Each episode without retries: one `requests`, one claim, one upload.
        result.retries = sum(d["attempts"] - 3 for d in done)
        result.stalled_s = round(max((d["seconds"] for d in done), default=0.0), 1)
        cut = next((d for d in done if d["i"] == args.cut_after), None)
        result.cut_upload_sends = cut["upload_sends"] if cut and args.cut_when != "any" else 0
        result.listening = topo.listening()
        result.stray_listeners = [f"{ns} {a}" for ns, addrs in result.listening.items() for a in addrs
                                  if not _allowed(a)]
        procs.stop_all()  # the gateway's journal is read once the gateway is gone
        decided = [ev.time_ns for ev in Journal(data / "gateway" / "journal", "gateway").read()
                   if ev.type == "episode.accepted" and ev.causation == f"{USER}/{ROBOT}-upload-{args.cut_after}"]
        result.cut_upload_decided = ("before the cut" if decided and decided[0] < cut_down_ns else
                                     "during the cut" if decided and decided[0] < cut_up_ns else
                                     "after the cut" if decided else "never")
        # The answer was lost with the link: the gateway had decided before the link was back, and the
        # robot had to send again (its retry got the first answer: no second episode, see `duplicated`).
        result.cut_answer_lost = bool(decided) and decided[0] < cut_up_ns and result.cut_upload_sends > 1
        asked = {r1["request_id"]: first, r2["request_id"]: args.episodes - first}
        by_id = {r["request_id"]: r for r in audit}
        result.requests_filled = {rid: f"{by_id[rid]['done']}/{n}" for rid, n in asked.items()}
        for d in done:
            result.policies[d["policy"]] = result.policies.get(d["policy"], 0) + 1
        result.heard_live = [d["heard"] for d in heard]
        checks = {
            "every episode uploaded and accepted once":
                result.uploaded == args.episodes == result.accepted_at_gateway,
            "each request exactly filled":
                all(a == b for a, b in (v.split("/") for v in result.requests_filled.values())),
            "v1 then v2 run": result.policies == {v1["version"]: first, v2["version"]: args.episodes - first},
            "v2's promotion heard live": v2["version"] in result.heard_live,
            "none lost": not result.lost, "none duplicated": not result.duplicated,
            "listeners on namespace addresses only": not result.stray_listeners}
        return result.judged(checks)
    finally:
        procs.stop_all()
        teardown(topo.tag, None)
        result.wall_s = round(time.monotonic() - t0, 1)
        guard_proc.terminate()
        guard_proc.wait()
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"netns: kept {work} (logs in {logs})", file=sys.stderr)


def run_sim(args: argparse.Namespace, topo: Topology, procs: Processes, data: Path, work: Path, endpoint_b: str,
            result: Result) -> Result:
    """--robot sim: the robot is `python -m robots.sim` (MuJoCo, its planner as the teleoperator, its
    durable outbox), on a teleop request; the link is cut once --cut-after of its episodes are in."""
    req = fleet_cli(topo.site_a, data, "requests", "create", "--task", "drive to the goal", "--users", USER,
                    "--episodes", str(args.episodes), "--lease-s", "600")
    workers, report = work / "workers.json", work / "sim-report.json"
    workers.write_text(json.dumps({USER: PASSWORD}))
    procs.start("worker", topo.robots, "-m", "robots.sim", "--data", str(data), "--workers", str(workers),
                "--robots-per-user", "1", "--max-episodes", str(args.episodes), "--max-duration", "40",
                "--report", str(report), "--site-id", Site(data).site_id,
                "--bus-config", str(robot_host(work, data, endpoint_b)))
    result.cut_when = "any"

    def accepted() -> list[dict[str, Any]]:
        return [e for e in fleet_episodes(topo.site_a, data) if e["user"] == USER]

    wait_for(f"{args.cut_after} episodes before the cut", lambda: len(accepted()) >= args.cut_after,
             args.sim_timeout_s, procs)
    topo.set_link(args.link, up=False)
    before = len(accepted())  # asked inside site A, which the cut does not reach
    print(f"netns: link {args.link} down for {args.cut_s:g} s after {before} episodes", file=sys.stderr)
    time.sleep(args.cut_s)
    result.done_during_cut = len(accepted()) - before
    topo.set_link(args.link, up=True)
    print("netns: link restored", file=sys.stderr)
    worker = procs.procs["worker"]
    try:
        worker.wait(args.sim_timeout_s)
    except subprocess.TimeoutExpired:
        raise NetnsError(f"the sim robot did not finish; its log: {procs.logs / 'worker.log'}") from None
    if worker.returncode != 0:
        raise NetnsError(f"the sim robot failed ({worker.returncode}); its log: {procs.logs / 'worker.log'}")
    robot = json.loads(report.read_text())["robots"][0]
    theirs = [e["sha"] for e in accepted()]
    mine = [sha for sha in robot["submitted"] if robot["results"].get(sha, {}).get("accepted")]
    result.uploaded = len(set(mine))
    result.accepted_at_gateway = len(theirs)
    result.lost = len(set(mine) - set(theirs)) + len(robot["pending"])
    result.duplicated = (len(theirs) - len(set(theirs))) + len(set(theirs) - set(mine))
    audit = {r["request_id"]: r for r in fleet_cli(topo.site_a, data, "requests", "list")}
    result.requests_filled = {req["request_id"]: f"{audit[req['request_id']]['done']}/{args.episodes}"}
    result.policies = {"teleop": len(mine)}
    result.listening = topo.listening()
    result.stray_listeners = [f"{ns} {a}" for ns, addrs in result.listening.items() for a in addrs if not _allowed(a)]
    checks = {"every episode uploaded and accepted once": result.uploaded == args.episodes == len(theirs),
              "the request exactly filled": audit[req["request_id"]]["done"] == args.episodes,
              "none lost": not result.lost, "none duplicated": not result.duplicated,
              "listeners on namespace addresses only": not result.stray_listeners}
    return result.judged(checks)


def robot_host(work: Path, data: Path, endpoint: str) -> Path:
    """What a robot's own machine holds: the three files of its certificate (`fleet certs robot`) and a bus
    config naming them (relative paths: beside it). The sim robots get nothing else of the site."""
    store = CertStore(data)
    tls = store.client_tls("robot", ROBOT)
    host = work / "robot-host"
    host.mkdir(parents=True, exist_ok=True)
    for src, name in ((tls.root_ca, "ca.pem"), (tls.cert, f"{ROBOT}.pem"), (tls.key, f"{ROBOT}.key")):
        assert src is not None
        (host / name).write_bytes(Path(src).read_bytes())
        (host / name).chmod(0o600)
    BusConfig(endpoints=[endpoint], tls=TlsConfig(root_ca="ca.pem", cert=f"{ROBOT}.pem", key=f"{ROBOT}.key")).save(
        host / "bus.json")
    return host / "bus.json"


def run_learner(args: argparse.Namespace, topo: Topology, procs: Processes, data: Path, work: Path,
                endpoint_b: str, result: Result) -> Result:
    """--loop learner: the whole loop. The online learner (site A) publishes the shipped policy on the empty
    site and opens a request for it; `python -m robots.sim` (the robots' host, TLS with the robot's
    certificate, via router B) drives it in policy mode; the learner learns their recordings and publishes
    and promotes versions, opening a request for each; the robots run them. The link is cut while they
    drive (--cut-when answer: with the gateway's answer to an upload on it); the robots finish (SIGUSR1)
    once an accepted episode ran a version the learner trained and an episode was accepted after the cut."""
    result.loop, result.cut_when = "learner", args.cut_when
    workers, report = work / "workers.json", work / "sim-report.json"
    workers.write_text(json.dumps({USER: PASSWORD}))
    bus = robot_host(work, data, endpoint_b)
    first = wait_for("the learner's first version and its request", lambda: (
        st := ask(topo.site_a, data, "learner")) and st.get("request") and st, args.sim_timeout_s, procs)
    shipped = first["versions"][0]["version"]
    print(f"netns: the learner published {shipped} and opened {first['request']}", file=sys.stderr)
    procs.start("worker", topo.robots, "-m", "robots.sim", "--data", str(work / "robot-host" / "data"),
                "--workers", str(workers), "--robots-per-user", str(args.sim_robots), "--max-duration", "15",
                "--report", str(report), "--site-id", Site(data).site_id, "--bus-config", str(bus))

    def accepted() -> list[dict[str, Any]]:
        return [e for e in ask(topo.site_a, data, "episodes") if e["user"] == USER and e["accepted"]]

    wait_for(f"{args.cut_after} episodes before the cut", lambda: len(accepted()) >= args.cut_after,
             args.sim_timeout_s, procs)
    ns, dev = topo.links[args.link]
    cutter = subprocess.Popen(["ip", "-n", ns, "-batch", "-"], stdin=subprocess.PIPE, text=True)
    gateway_pid, blobs = 0, data / "gateway" / "blobs"
    if args.cut_when == "answer":
        # The next recording the gateway stores (fsync, then it decides, journals and answers): cut then, the
        # gateway held for the moment the link takes to go down, so that its answer leaves into the cut link.
        known = {b.name for b in blobs.glob("*/*")}
        deadline = time.monotonic() + args.sim_timeout_s
        while not ({b.name for b in blobs.glob("*/*")} - known):
            if time.monotonic() > deadline:
                raise NetnsError("no upload reached the gateway to cut under")
            time.sleep(0.001)
        gateway_pid = procs.procs["gateway"].pid
        os.kill(gateway_pid, signal.SIGSTOP)
    cut_down_ns = cut_link(cutter, dev, gateway_pid)
    before = len(accepted())  # asked inside site A, which a cut of either link leaves whole
    print(f"netns: link {args.link} down for {args.cut_s:g} s after {before} episodes", file=sys.stderr)
    time.sleep(args.cut_s)
    result.done_during_cut = len(accepted()) - before
    cut_up_ns = time.time_ns()
    topo.set_link(args.link, up=True)
    print("netns: link restored", file=sys.stderr)

    def finished() -> bool:
        st = ask(topo.site_a, data, "learner")
        trained = {v["version"] for v in st["versions"][1:]}
        eps = accepted()
        after = [e for e in eps if e["time_ns"] > cut_up_ns]
        return bool(after) and any(e["policy_version"] in trained for e in eps)

    wait_for("an accepted episode after the cut, and one that ran a version the learner trained", finished,
             args.sim_timeout_s, procs)
    worker = procs.procs["worker"]
    worker.send_signal(signal.SIGUSR1)  # finish: no new claims; the episodes being driven are uploaded
    try:
        worker.wait(args.sim_timeout_s)
    except subprocess.TimeoutExpired:
        raise NetnsError(f"the sim robots did not finish; their log: {procs.logs / 'worker.log'}") from None
    if worker.returncode != 0:
        raise NetnsError(f"the sim robots failed ({worker.returncode}); their log: {procs.logs / 'worker.log'}")
    robots = json.loads(report.read_text())["robots"]
    everything = [e for e in ask(topo.site_a, data, "episodes") if e["user"] == USER]
    theirs = [e["sha"] for e in everything if e["accepted"]]
    mine = [sha for r in robots for sha in r["submitted"] if r["results"].get(sha, {}).get("accepted")]
    pending = [sha for r in robots for sha in r["pending"]]
    result.uploaded, result.accepted_at_gateway = len(set(mine)), len(theirs)
    result.rejected = sum(1 for e in everything if not e["accepted"])
    result.episodes = sum(len(r["submitted"]) for r in robots)
    refused = {sha: res["error"] for r in robots for sha, res in r["results"].items() if "error" in res}
    result.refused = len(refused)
    result.duplicated = (len(theirs) - len(set(theirs))) + len(set(theirs) - set(mine)) + (len(mine) - len(set(mine)))
    # The learner catches up on the last episodes before it is stopped, so that its journal can be compared.
    wait_for("the learner to learn every accepted episode",
             lambda: ask(topo.site_a, data, "learner")["episodes"] >= len(theirs), 120, procs)
    st = ask(topo.site_a, data, "learner")
    result.trained = [v["version"] for v in st["versions"][1:]]
    for e in everything:
        if e["accepted"]:
            result.policies[e["policy_version"]] = result.policies.get(e["policy_version"], 0) + 1
    result.trained_episodes = sum(n for v, n in result.policies.items() if v in result.trained)
    audit = {r["request_id"]: r for r in fleet_cli(topo.site_a, data, "requests", "list")}
    per_request: dict[str, int] = {}
    for e in everything:
        if e["accepted"]:
            per_request[e["request_id"]] = per_request.get(e["request_id"], 0) + 1
    result.requests_filled = {rid: f"{audit[rid]['done']}/{n}" for rid, n in per_request.items()}
    result.listening = topo.listening()
    result.stray_listeners = [f"{ns} {a}" for ns, addrs in result.listening.items() for a in addrs if not _allowed(a)]
    procs.stop_all()  # the journals are read once their writers are gone
    learned = [ev.body["sha"] for ev in Journal(data / "learner" / "journal", "learner").read()
               if ev.type == "episode.learned"]
    result.learned_once = sorted(learned) == sorted(theirs)
    gateway = list(Journal(data / "gateway" / "journal", "gateway").read())
    # A recording the gateway refused (moved to the robot's outbox/failed: never accepted nor rejected) is a
    # lost episode too; so was one whose claim a promotion dropped before the learner drained old requests.
    result.lost = len(set(mine) - set(theirs)) + len(pending) + result.refused
    result.refusals = sorted({f"{e.get('code')}: {e.get('message', '')[:120]}" for e in refused.values()})
    decided = {ev.body["sha"]: ev.time_ns for ev in gateway if ev.type in ("episode.accepted", "episode.rejected")}
    # An answer lost with the link: the robots sent an upload again and got the gateway's first answer
    # (`duplicate`), for an upload the gateway had decided before the link was back.
    again = [sha for r in robots for sha, res in r["results"].items() if res.get("duplicate")]
    result.cut_answer_lost = any(decided.get(sha, cut_up_ns) < cut_up_ns for sha in again)
    result.cut_upload_sends = len(again)
    result.cut_upload_decided = ("during the cut" if any(cut_down_ns <= t < cut_up_ns for t in decided.values())
                                 else "none during the cut")
    checks = {
        "every upload the robots saw accepted is at the gateway once": result.uploaded == len(theirs),
        "nothing left in the outboxes": not pending, "no recording refused": not result.refused,
        "each request's count is its accepted episodes":
            all(a == b for a, b in (v.split("/") for v in result.requests_filled.values())),
        "the shipped policy published first, then versions the learner trained from it":
            not first["versions"][0]["episodes"] and bool(result.trained),
        "an accepted episode ran a version the learner trained": result.trained_episodes > 0,
        "the learner learned each accepted episode once": result.learned_once,
        "none lost": not result.lost, "none duplicated": not result.duplicated,
        "listeners on namespace addresses only": not result.stray_listeners}
    return result.judged(checks)


def ask(ns: str, data: Path, what: str) -> Any:
    """The gateway's episodes or the learner's status, asked as the operator inside site A."""
    out = sh("ip", "netns", "exec", ns, sys.executable, str(Path(__file__).resolve()), "ask", what, "--data",
             str(data), cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}).stdout
    return json.loads(out)


def fleet_episodes(ns: str, data: Path) -> list[dict[str, Any]]:
    """The gateway's account of every episode, asked as the operator inside site A."""
    out = sh("ip", "netns", "exec", ns, sys.executable, str(Path(__file__).resolve()), "episodes", "--data",
             str(data), cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}).stdout
    return json.loads(out)


def _allowed(addr: str) -> bool:
    host = addr.rsplit(":", 1)[0].strip("[]").split("%")[0]
    if host in ("*", "0.0.0.0", "::"):
        return False
    return any(ipaddress.ip_address(host) in net for net in ALLOWED_NETS)


def _ask(session: Any, key: str, payload: bytes, attachment: bytes | None = None, timeout: float = 4.0) -> Any:
    """One try of a command. An error reply that is not the gateway's msgpack is the bus's own (a router
    whose route to the gateway went away while the query was out answers b"Timeout"): transient, like silence."""
    for reply in session.get(key, payload=payload, attachment=attachment, timeout=timeout):
        if reply.ok is not None:
            return codec.unpack(reply.ok.payload.to_bytes(), max_bytes=1 << 31)
        raw = reply.err.payload.to_bytes()
        try:
            err = codec.unpack(raw)
        except FleetError:
            raise FleetError("bus", f"the bus answered {key} with an error: {raw[:200]!r}") from None
        raise FleetError.from_dict(err)
    raise FleetError("unavailable", f"nobody answered {key} within {timeout:g} s")


def worker(args: argparse.Namespace) -> int:
    """The robot: hear the live policy, fetch it, claim, drive with it (synthetic), upload, in a loop."""
    import numpy as np
    import onnxruntime as ort

    site = Site(args.data)
    tls = CertStore(args.data).client_tls("robot", ROBOT)  # on a real robot: the three files copied there
    cfg = BusConfig(endpoints=[args.endpoint], user=USER, password=bus_key(site.site_id, USER, PASSWORD), tls=tls)
    session = open_session(cfg, persistent=True)
    out = open(args.out, "a")  # noqa: SIM115 - closed in finally; written from two threads under `lock`
    lock = threading.Lock()
    attempts = 0

    def note(d: dict[str, Any]) -> None:
        with lock:
            out.write(json.dumps(d) + "\n")
            out.flush()

    sends: dict[str, int] = {}

    def command(name: str, command_id: str, body: dict[str, Any], bulk: bytes | None = None,
                give_up_s: float = args.give_up_s) -> Any:
        nonlocal attempts
        # A retry after a lost answer carries the same command_id: the gateway answers with the first answer.
        envelope = codec.pack({"command_id": command_id, "body": body})
        payload, attachment = (envelope, None) if bulk is None else (bulk, envelope)
        deadline = time.monotonic() + give_up_s
        while True:
            attempts += 1
            sends[command_id] = sends.get(command_id, 0) + 1
            try:
                return _ask(session, keys.user_command(USER, name), payload, attachment,
                            timeout=4.0 if bulk is None else 10.0)
            except FleetError as e:
                if e.code not in TRANSIENT or time.monotonic() > deadline:
                    raise
                print(f"robot: {name} {command_id}: {e}; retrying", flush=True)
                time.sleep(0.5)

    def fetch(what: str, get: Any) -> Any:
        deadline = time.monotonic() + args.give_up_s
        while True:
            try:
                return get()
            except FleetError as e:
                if time.monotonic() > deadline:
                    raise
                print(f"robot: {what}: {e}; retrying", flush=True)
                time.sleep(0.5)

    models: dict[str, Any] = {}  # version -> onnxruntime session, fetched once by hash

    def model_for(version: str) -> Any:
        if version not in models:
            live = fetch("live policy", lambda: policies.live(session, "control"))
            if live["version"] != version:
                raise FleetError("not_live", f"the request asks for {version}, the live version is {live['version']}")
            blob = fetch(f"model {live['sha']}", lambda: policies.fetch_model(session, live["sha"], timeout=10))
            models[version] = ort.InferenceSession(blob, providers=["CPUExecutionProvider"])
            print(f"robot: running {version} ({live['sha'][:12]}, {len(blob)} bytes)", flush=True)
        return models[version]

    # Promotions in real time (the Zenoh thread only writes a line; nothing here calls Zenoh).
    sub = policies.watch_live(session, "control", lambda d: note({"heard": d["version"]}))
    try:
        done, polls = 0, 0
        deadline = time.monotonic() + args.give_up_s
        t0 = time.monotonic()
        while done < args.episodes:
            polls += 1
            open_requests = command("requests", f"{ROBOT}-requests-{polls}", {})
            if not open_requests:
                if time.monotonic() > deadline:
                    raise FleetError("timeout", f"no open request after {done} episodes")
                attempts = 0  # waiting for the next request is no retry
                time.sleep(0.3)
                continue
            req = open_requests[0]
            run = model_for(req["policy"])
            claim = command("claim", f"{ROBOT}-claim-{done}", {"request_id": req["request_id"], "robot": ROBOT})
            wheels = run.run(["wheels"], {"obs": np.full((1, 4), 0.5, np.float32)})[0]
            big = done == args.big_at  # the one the run cuts the link under: ~12 MB, so that it takes a while
            rec = synthetic_recording(USER, claim["claim_id"], req["request_id"], robot=ROBOT, steps=120 if big else 20,
                                      frame_bytes=100_000 if big else 1000, seed=done, mode="policy",
                                      policy_version=req["policy"])
            note({"uploading": done, "bytes": len(rec), "sha": hashlib.sha256(rec).hexdigest()})
            res = command("upload", f"{ROBOT}-upload-{done}", {"claim_id": claim["claim_id"]}, bulk=rec)
            if not res.get("accepted"):
                raise FleetError("rejected", f"episode {done} was rejected: {res.get('reason')}")
            note({"i": done, "sha": res["sha"], "request": req["request_id"], "policy": req["policy"],
                  "wheels": [round(float(w), 4) for w in wheels[0]], "attempts": attempts,
                  "upload_sends": sends[f"{ROBOT}-upload-{done}"], "bytes": len(rec),
                  "seconds": time.monotonic() - t0})
            done += 1
            deadline = time.monotonic() + args.give_up_s
            time.sleep(args.interval_s)
            attempts, t0 = 0, time.monotonic()
    finally:
        sub.undeclare()
        session.close()
        out.close()
    return 0


def episodes(args: argparse.Namespace) -> int:
    """The gateway's episodes (or the learner's status), as the operator sees them (inside site A's namespace)."""
    session = open_session(Site(args.data).bus("admin"))
    try:
        if getattr(args, "what", "episodes") == "learner":
            print(json.dumps(client.call(session, keys.command("learner", "status"), timeout=5)))
        else:
            print(json.dumps(client.gateway(session, "episodes", {}, retry_s=10)))
    finally:
        session.close()
    return 0


def _interrupt(*_: object) -> None:
    """SIGTERM tears down like Ctrl-C (run's finally): namespaces and processes never outlive the run."""
    raise KeyboardInterrupt


def _seconds(text: str) -> float:
    """A duration above 0 s, checked before the namespaces are set up."""
    try:
        s = float(text)
    except ValueError:
        s = 0.0
    if s <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give a number of seconds above 0")
    return s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="multihost.py", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="the whole run: namespaces, routers, services, robot, a link cut, the count")
    r.add_argument("--cut-s", type=_seconds, default=20.0, help="how long the link stays down")
    r.add_argument("--link", choices=["trunk", "robots"], default="trunk",
                   help="trunk: between the two site routers; robots: between router B and the robots' host")
    r.add_argument("--episodes", type=int, default=12)
    r.add_argument("--cut-after", type=int, default=3, help="episodes done before the link is cut")
    r.add_argument("--interval-s", type=float, default=0.3, help="pause between episodes")
    r.add_argument("--cut-when", choices=["answer", "upload", "any"], default="answer",
                   help="answer: once the gateway has stored the upload of episode --cut-after, before its answer "
                   "is back; upload: while that upload (a large one) is on its way; any: as soon as --cut-after "
                   "episodes are done, wherever the robot is")
    r.add_argument("--lease-ms", type=int, default=0, help="the routers' link lease (default Zenoh's 10 s): a "
                   "cut longer than it drops the link between the routers and what was in flight on it")
    r.add_argument("--robot", choices=["synthetic", "sim"], default="synthetic",
                   help="synthetic: the policy loop with the robot's certificate (TLS to router B); sim: "
                   "python -m robots.sim (MuJoCo) on a teleop request, with the same certificate (--bus-config)")
    r.add_argument("--loop", choices=["operator", "learner"], default="operator",
                   help="operator: the operator publishes the versions and requests; learner: the whole loop, the "
                   "online learner (site A) and python -m robots.sim in policy mode (implies --robot sim)")
    r.add_argument("--sim-robots", type=int, default=2, help="with --loop learner: sim robots of the worker")
    r.add_argument("--sim-timeout-s", type=float, default=600.0, help="with --robot sim: how long each wait may take")
    r.add_argument("--tag", help="the namespaces' suffix (hex; default: random)")
    r.add_argument("--workdir", help="where the site's data and the logs go (default: a temporary folder)")
    r.add_argument("--keep", action="store_true", help="keep the work folder (logs) afterwards")
    r.add_argument("--json", action="store_true", help="print the result as one JSON object")
    w = sub.add_parser("worker", help="(inside the robots' namespace) the robot")
    w.add_argument("--data", type=Path, required=True)
    w.add_argument("--endpoint", required=True)
    w.add_argument("--episodes", type=int, required=True)
    w.add_argument("--interval-s", type=float, default=0.3)
    w.add_argument("--give-up-s", type=float, default=180.0)
    w.add_argument("--out", type=Path, required=True)
    w.add_argument("--big-at", type=int, default=-1, help="the episode whose recording is large (~12 MB)")
    e = sub.add_parser("episodes", help="(inside site A's namespace) the gateway's episodes")
    e.add_argument("--data", type=Path, required=True)
    a = sub.add_parser("ask", help="(inside site A's namespace) the gateway's episodes or the learner's status")
    a.add_argument("what", choices=["episodes", "learner"])
    a.add_argument("--data", type=Path, required=True)
    g = sub.add_parser("guard", help="(started by run) tear the namespaces down once the run is gone")
    g.add_argument("--tag", required=True)
    g.add_argument("--owner", type=int, required=True)
    g.add_argument("--workdir", required=True)
    g.add_argument("--keep", action="store_true")
    sub.add_parser("clean", help="delete the namespaces of runs that are gone")
    args = parser.parse_args(argv)
    if args.cmd == "worker":
        return worker(args)
    if args.cmd in ("episodes", "ask"):
        return episodes(args)
    if args.cmd == "guard":
        return guard(args)
    if args.cmd == "clean":
        print(json.dumps({"cleaned": reap_stale()}))
        return 0
    if args.tag and not re.fullmatch(r"[0-9a-f]{4,8}", args.tag):
        parser.error("--tag: 4-8 hex digits (interface names are at most 15 characters)")
    if args.loop == "learner" and args.cut_when == "upload":
        parser.error("--loop learner: --cut-when answer or any (its robots' recordings are all small)")
    if args.loop == "operator" and not 0 < args.cut_after < args.episodes - 1:
        parser.error("--cut-after must be at least 1 and below --episodes - 1, so that the cut falls inside the run")
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        res = run(args)
    except NetnsError as e:
        print(f"netns: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(asdict(res)))
    else:
        print(f"link {res.link} cut for {res.cut_s:g} s: {res.uploaded} episodes uploaded, "
              f"{res.accepted_at_gateway} accepted at the gateway, {res.lost} lost, {res.duplicated} duplicated; "
              f"requests {res.requests_filled}, policies {res.policies}, heard live {res.heard_live}; "
              f"{res.retries} retries, {res.done_during_cut} done during the cut, longest episode {res.stalled_s} s; "
              f"{res.wall_s} s; listeners {res.listening}"
              f"{'; STRAY ' + str(res.stray_listeners) if res.stray_listeners else ''}")
    return 0 if res.ok else 1


if __name__ == "__main__":
    sys.exit(main())
