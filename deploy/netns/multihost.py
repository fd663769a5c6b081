#!/usr/bin/env python3
"""Several hosts on one machine: Linux network namespaces joined by veth pairs, a router per site.

    fleet-site-a-<tag>   10.200.1.1   router A (the site's, TLS + mTLS + user/password + ACL) and the gateway
          | veth "trunk" 10.200.1.0/24
    fleet-site-b-<tag>   10.200.1.2, 10.200.2.1   router B, which connects to router A
          | veth "robots" 10.200.2.0/24
    fleet-robots-<tag>   10.200.2.2   a robot-side worker (user alice, robot r1's certificate) via router B

The worker claims a slot of a recording request and uploads a synthetic recording, in a loop. While
it runs, one link is cut (`ip link set ... down` inside a namespace) for --cut-s seconds and restored.
The worker retries each command with the same command_id; the gateway answers a repeat with its
first answer. At the end the episodes the worker saw accepted are compared with the gateway's: none
may be missing, none may be there twice. Everything is torn down at the end, also on Ctrl-C.

Addresses exist only inside the namespaces (nothing is added to the host's own network), and every
process binds to a namespace address or loopback (checked with `ss`). Needs root and `ip netns`.

    python deploy/netns/multihost.py run --cut-s 20            # deploy/netns/run.sh does this
    python deploy/netns/multihost.py run --cut-s 3 --json      # what tests/deploy runs
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))  # run as a script from a checkout: `fleet` is the repository's

from fleet import client, codec, keys  # noqa: E402
from fleet.certs import CertStore  # noqa: E402
from fleet.errors import FleetError  # noqa: E402
from fleet.session import BusConfig, bus_key, open_session  # noqa: E402
from fleet.site import Site  # noqa: E402
from fleet.testing import synthetic_recording  # noqa: E402

USER, PASSWORD, ROBOT = "alice", "alice-password", "r1"
PORT = 7447
A_TRUNK, B_TRUNK, B_ROBOTS, R_ROBOTS = "10.200.1.1", "10.200.1.2", "10.200.2.1", "10.200.2.2"
ALLOWED_NETS = [ipaddress.ip_network("10.200.0.0/16"), ipaddress.ip_network("127.0.0.0/8"),
                ipaddress.ip_network("::1/128")]


class NetnsError(RuntimeError):
    pass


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
    probe = f"fleet-probe-{secrets.token_hex(3)}"
    made = sh("ip", "netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` does not work here: {made.stderr.strip()}"
    sh("ip", "netns", "del", probe, check=False)
    return None


@dataclass
class Topology:
    tag: str
    site_a: str = ""
    site_b: str = ""
    robots: str = ""
    links: dict[str, tuple[str, str]] = field(default_factory=dict)  # name -> (namespace, interface) of one end

    def __post_init__(self) -> None:
        self.site_a, self.site_b, self.robots = (f"fleet-{n}-{self.tag}" for n in ("site-a", "site-b", "robots"))

    @property
    def namespaces(self) -> list[str]:
        return [self.site_a, self.site_b, self.robots]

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

    def down(self) -> None:
        for ns in self.namespaces:  # deleting a namespace deletes its veth ends, and so their peers
            sh("ip", "netns", "del", ns, check=False)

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
        time.sleep(0.5)


def read_progress(path: Path) -> list[dict[str, Any]]:
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except FileNotFoundError:
        return []


@dataclass
class Result:
    link: str
    cut_s: float
    episodes: int
    uploaded: int = 0  # episodes the worker saw accepted
    accepted_at_gateway: int = 0
    lost: int = 0  # accepted by the worker's account, missing at the gateway
    doubled: int = 0  # at the gateway more than once, or beyond the worker's uploads
    retries: int = 0  # command sends beyond the first, over the whole run
    done_during_cut: int = 0
    stalled_s: float = 0.0  # the longest wait of one episode (the cut shows here)
    request_filled: int = 0
    listening: dict[str, list[str]] = field(default_factory=dict)
    stray_listeners: list[str] = field(default_factory=list)
    ok: bool = False


def run(args: argparse.Namespace) -> Result:
    why = netns_unavailable()
    if why:
        raise NetnsError(why)
    work = Path(args.workdir or tempfile.mkdtemp(prefix="fleet-netns-"))
    data, logs = work / "site", work / "logs"
    topo = Topology(secrets.token_hex(2))
    procs = Processes(logs)
    result = Result(args.link, args.cut_s, args.episodes)
    try:
        topo.up()
        site = Site(data)
        site.init(PORT, A_TRUNK, tls=True)
        store = CertStore(data)
        store.ensure_site(hosts=[A_TRUNK, B_ROBOTS], dns=[])  # one router certificate names both routers
        store.issue("robot", ROBOT)
        endpoint_a, endpoint_b = f"tls/{A_TRUNK}:{PORT}", f"tls/{B_ROBOTS}:{PORT}"
        procs.start("router-a", topo.site_a, "-m", "fleet.router", "--data", str(data))
        procs.start("gateway", topo.site_a, "-m", "services.fleet_gateway", "--data", str(data))
        procs.start("router-b", topo.site_b, "-m", "fleet.router", "--data", str(data), "--name", "site-b",
                    "--listen", endpoint_b, "--connect", endpoint_a)
        wait_for("the gateway", lambda: "gateway" in fleet_cli(topo.site_a, data, "status").get("services", []),
                 60, procs)
        fleet_cli(topo.site_a, data, "users", "add", USER, "--password-stdin", stdin=PASSWORD + "\n")
        req = fleet_cli(topo.site_a, data, "requests", "create", "--task", "drive to the goal", "--users", USER,
                        "--episodes", str(args.episodes), "--lease-s", "600")
        progress = work / "worker.jsonl"
        procs.start("worker", topo.robots, str(Path(__file__).resolve()), "worker", "--data", str(data),
                    "--endpoint", endpoint_b, "--request", req["request_id"], "--episodes", str(args.episodes),
                    "--interval-s", str(args.interval_s), "--out", str(progress))
        wait_for(f"{args.cut_after} episodes before the cut", lambda: len(read_progress(progress)) >= args.cut_after,
                 90, procs)
        before = len(read_progress(progress))
        topo.set_link(args.link, up=False)
        print(f"netns: link {args.link} down for {args.cut_s:g} s after {before} episodes", file=sys.stderr)
        time.sleep(args.cut_s)
        result.done_during_cut = len(read_progress(progress)) - before
        topo.set_link(args.link, up=True)
        print("netns: link restored", file=sys.stderr)
        worker = procs.procs["worker"]
        try:
            worker.wait(args.cut_s + 120)
        except subprocess.TimeoutExpired:
            raise NetnsError(f"the worker did not finish; its log: {logs / 'worker.log'}") from None
        if worker.returncode != 0:
            raise NetnsError(f"the worker failed ({worker.returncode}); its log: {logs / 'worker.log'}")
        done = read_progress(progress)
        audit = json.loads(sh("ip", "netns", "exec", topo.site_a, sys.executable, str(Path(__file__).resolve()),
                              "audit", "--data", str(data), "--request", req["request_id"],
                              cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}).stdout)
        mine = [d["sha"] for d in done]
        theirs = [e["sha"] for e in audit["episodes"] if e["user"] == USER and e.get("accepted", True)]
        result.uploaded = len(set(mine))
        result.accepted_at_gateway = len(theirs)
        result.lost = len(set(mine) - set(theirs))
        result.doubled = (len(theirs) - len(set(theirs))) + len(set(theirs) - set(mine))
        result.retries = sum(d["attempts"] - 2 for d in done)  # one claim + one upload each without retries
        result.stalled_s = round(max((d["seconds"] for d in done), default=0.0), 1)
        result.request_filled = audit["request"]["episodes"] - audit["request"]["free"]
        result.listening = topo.listening()
        result.stray_listeners = [f"{ns} {a}" for ns, addrs in result.listening.items() for a in addrs
                                  if not _allowed(a)]
        result.ok = (result.uploaded == args.episodes == result.accepted_at_gateway == result.request_filled
                     and not result.lost and not result.doubled and not result.stray_listeners)
        return result
    finally:
        procs.stop_all()
        topo.down()
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"netns: kept {work} (logs in {logs})", file=sys.stderr)


def _allowed(addr: str) -> bool:
    host = addr.rsplit(":", 1)[0].strip("[]").split("%")[0]
    if host in ("*", "0.0.0.0", "::"):
        return False
    return any(ipaddress.ip_address(host) in net for net in ALLOWED_NETS)


def worker(args: argparse.Namespace) -> int:
    """The robot side: claim, record (synthetic), upload, in a loop; each command retried with its own id."""
    site = Site(args.data)
    tls = CertStore(args.data).client_tls("robot", ROBOT)  # on a real robot: the three files copied there
    cfg = BusConfig(endpoints=[args.endpoint], user=USER, password=bus_key(site.site_id, USER, PASSWORD), tls=tls)
    session = open_session(cfg, persistent=True)
    attempts = 0

    def counted(key_command: str, i: int, body: dict[str, Any], bulk: bytes | None = None) -> Any:
        nonlocal attempts
        # One command_id per episode and step: a retry after a lost answer gets the first answer back.
        command_id = f"{ROBOT}-{key_command}-{i}"
        key = keys.user_command(USER, key_command)
        envelope = codec.pack({"command_id": command_id, "body": body})
        payload, attachment = (envelope, None) if bulk is None else (bulk, envelope)
        deadline = time.monotonic() + args.give_up_s
        while True:
            attempts += 1
            try:
                return _ask(session, key, payload, attachment)
            except FleetError as e:
                if e.code not in TRANSIENT or time.monotonic() > deadline:
                    raise
                print(f"worker: {key_command} {i}: {e}; retrying with the same command_id", flush=True)
                time.sleep(0.5)

    try:
        with open(args.out, "a") as out:
            for i in range(args.episodes):
                attempts, t0 = 0, time.monotonic()
                claim = counted("claim", i, {"request_id": args.request, "robot": ROBOT})
                rec = synthetic_recording(USER, claim["claim_id"], args.request, robot=ROBOT, steps=20, seed=i)
                res = counted("upload", i, {"claim_id": claim["claim_id"]}, bulk=rec)
                if not res.get("accepted"):
                    raise FleetError("rejected", f"episode {i} was rejected: {res.get('reason')}")
                out.write(json.dumps({"i": i, "sha": res["sha"], "attempts": attempts,
                                      "seconds": time.monotonic() - t0}) + "\n")
                out.flush()
                time.sleep(args.interval_s)
    finally:
        session.close()
    return 0


TRANSIENT = ("unavailable", "bus")


def _ask(session: Any, key: str, payload: bytes, attachment: bytes | None, timeout: float = 4.0) -> Any:
    """One try of a command. An error reply that is not the gateway's msgpack is the bus's own (a router
    whose route to the gateway went away while the query was out, e.g. "Timeout"): transient, like silence."""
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


def audit(args: argparse.Namespace) -> int:
    """The gateway's account, as the operator sees it: every episode, and the request."""
    site = Site(args.data)
    session = open_session(site.bus("admin"))
    try:
        episodes = client.gateway(session, "episodes", {}, retry_s=10)
        request = next(r for r in client.gateway(session, "request.list", {}, retry_s=10)
                       if r["request_id"] == args.request)
    finally:
        session.close()
    print(json.dumps({"episodes": episodes, "request": request}))
    return 0


def _interrupt(*_: object) -> None:
    """SIGTERM tears down like Ctrl-C (run's finally): namespaces and processes never outlive the run."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="multihost.py", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="the whole run: namespaces, routers, gateway, worker, a link cut, the count")
    r.add_argument("--cut-s", type=float, default=20.0, help="how long the link stays down")
    r.add_argument("--link", choices=["trunk", "robots"], default="trunk",
                   help="trunk: between the two site routers; robots: between router B and the robots' host")
    r.add_argument("--episodes", type=int, default=12)
    r.add_argument("--cut-after", type=int, default=3, help="episodes done before the link is cut")
    r.add_argument("--interval-s", type=float, default=0.3, help="pause between episodes")
    r.add_argument("--workdir", help="where the site's data and the logs go (default: a temporary folder)")
    r.add_argument("--keep", action="store_true", help="keep the work folder (logs) afterwards")
    r.add_argument("--json", action="store_true", help="print the result as one JSON object")
    w = sub.add_parser("worker", help="(inside the robots' namespace) the robot-side loop")
    w.add_argument("--data", type=Path, required=True)
    w.add_argument("--endpoint", required=True)
    w.add_argument("--request", required=True)
    w.add_argument("--episodes", type=int, required=True)
    w.add_argument("--interval-s", type=float, default=0.3)
    w.add_argument("--give-up-s", type=float, default=180.0)
    w.add_argument("--out", type=Path, required=True)
    a = sub.add_parser("audit", help="(inside site A's namespace) the gateway's episodes and the request")
    a.add_argument("--data", type=Path, required=True)
    a.add_argument("--request", required=True)
    args = parser.parse_args(argv)
    if args.cmd == "worker":
        return worker(args)
    if args.cmd == "audit":
        return audit(args)
    if args.cut_after >= args.episodes:
        parser.error("--cut-after must be below --episodes, so that the cut falls inside the run")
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
              f"{res.accepted_at_gateway} accepted at the gateway, {res.lost} lost, {res.doubled} doubled; "
              f"{res.retries} retries, {res.done_during_cut} done during the cut, longest episode {res.stalled_s} s; "
              f"listeners {res.listening}{'; STRAY ' + str(res.stray_listeners) if res.stray_listeners else ''}")
    return 0 if res.ok else 1


if __name__ == "__main__":
    sys.exit(main())
