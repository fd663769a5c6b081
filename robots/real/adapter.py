"""The real-robot adapter: one process on the robot's companion computer.

    python -m robots.real --port /dev/ttyUSB0 --user alice --password-file pw --site-id SITE \\
        --endpoint tcp/10.0.0.2:7447 [--bus-config FILE] [--camera 0|file.mp4] [--pose udp:0.0.0.0:5005|bus|none] \\
        [--controller udp:127.0.0.1:5006 | --operator script.json] [--auto --goal 3,0 --episodes 1]

It joins the bus as the worker's user exactly as a simulated robot does (robots/app), drives the
robot over its serial line, and runs the app loop at 10 Hz: the shell below only sequences the
flow (claim, checks, start, review, submit) around `RobotApp.tick`, with every bus call off the loop
on a worker thread so the heartbeat and the stops never wait for the network.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import logging
import os
import queue
import select
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bus.errors import FleetError
from bus.runner import exit_process
from bus.session import BusConfig, bus_key
from contracts.policy.observations import ObsSpec
from robots.app import episode as E
from robots.app.ekf import PoseEKF
from robots.app.fleet_link import FleetLink
from robots.app.interfaces import Camera, Operator, PoseSource
from robots.app.operator import ScriptedOperator
from robots.app.policy import PolicyDriver, PolicyRunner
from robots.app.runner import RobotApp
from robots.real.body import SerialBody
from robots.real.camera import OpenCvCamera
from robots.real.controller import UdpController
from robots.real.pose_source import BusPoseSource, UdpPoseSource
from robots.real.serial_link import SerialLink

log = logging.getLogger("robots.real")


class Shell:
    """Sequences one episode after another around the app loop. `--auto`: no worker at the screen:
    claim the first request offered, keep every uploadable recording. Otherwise the worker types
    commands (`console`): `requests`, `claim <request_id>`, `start [X,Y]`, `keep [stop_reason]`,
    `discard`."""

    def __init__(self, app: RobotApp, link: FleetLink, goal: tuple[float, float], auto: bool,
                 episodes: int | None):
        self.app, self.link, self.goal, self.auto, self.episodes = app, link, goal, auto, episodes
        self.bus = cf.ThreadPoolExecutor(1, thread_name_prefix="bus")
        self.pending: tuple[cf.Future, Callable[[Any], None]] | None = None
        self.finished = 0
        self.quitting = False  # `quit`, or the end of the console input
        self.next_try_ns = 0
        self.waiting_sha: str | None = None
        self.answers: list[dict[str, Any]] = []
        self.console: queue.Queue[str] = queue.Queue()
        self.announced = E.Phase.IDLE

    def read_console(self, stop: threading.Event) -> None:
        """Feeds stdin lines to `console`. Raw reads of fd 0 with a timeout, not `sys.stdin`: a thread
        blocked inside the buffered stdin at exit makes the interpreter abort ("could not acquire lock")."""

        def run() -> None:
            buf = b""
            while not stop.is_set():
                if not select.select([0], [], [], 0.2)[0]:
                    continue
                chunk = os.read(0, 4096)
                if not chunk:  # end of input: as `quit`
                    self.console.put("quit")
                    return
                *lines, buf = (buf + chunk).split(b"\n")
                for line in lines:
                    self.console.put(line.decode(errors="replace").strip())

        threading.Thread(target=run, name="console", daemon=True).start()

    def _command(self, line: str, now_ns: int) -> None:
        word, _, arg = line.partition(" ")
        ep = self.app.ep
        try:
            if word == "requests":
                self._later(self.link.requests, _print_requests)
            elif word == "claim" and arg:
                self._later(lambda: self.link.requests(), lambda rs: self._claim(
                    next((r for r in rs if r["request_id"] == arg), None) or _no_request(arg)))
            elif word in ("quit", "exit"):
                self.quitting = True
            elif word == "start" and not ep.claim_id:
                print("refused: claim a request first (`requests` lists them, `claim ID` takes one)", flush=True)
            elif word == "start":
                self.goal = _pair(arg) if arg else self.goal
                self.app.start(self.goal, now_ns)
            elif word == "keep" and ep.phase == E.Phase.STOPPED:
                self._submit(self.app.review(True, arg or None))
            elif word == "discard":
                self.app.ep = E.Episode(E.Phase.DISCARDED, claim_id=ep.claim_id, discard_reason="discarded")
            else:
                print(f"cannot {line!r} now (episode {ep.phase}); commands: requests, claim ID, start [X,Y], "
                      "keep [REASON], discard, quit", flush=True)
        except (E.Refused, argparse.ArgumentTypeError) as e:
            print(f"refused: {e}", flush=True)

    def _later(self, fn: Callable[[], Any], then: Callable[[Any], None]) -> None:
        self.pending = (self.bus.submit(fn), then)

    def done(self) -> bool:
        return self.quitting or (self.episodes is not None and self.finished >= self.episodes and self.pending is None)

    def advance(self, now_ns: int) -> None:
        if self.pending is None and not self.console.empty():
            self._command(self.console.get(), now_ns)
        if self.pending is not None:
            fut, then = self.pending
            if not fut.done():
                return
            self.pending = None
            try:
                then(fut.result())
            except (FleetError, E.Refused) as e:
                log.warning("%s", e)
                self.next_try_ns = now_ns + 2_000_000_000
            return
        ep = self.app.ep
        phase = ep.phase
        if phase != self.announced:
            self.announced = phase
            self._announce(ep)
        if phase in (E.Phase.IDLE, E.Phase.UPLOADED) or (phase == E.Phase.DISCARDED and ep.claim_id == ""):
            # no claim without a robot that answers: it would only fail its checks and hold the episode
            if self.auto and not self.done() and now_ns >= self.next_try_ns and self.app.reading.connected:
                self.next_try_ns = now_ns + 1_000_000_000
                self._later(self.link.requests, self._take_first)
        elif phase == E.Phase.CHECKS and now_ns >= self.next_try_ns:
            self.next_try_ns = now_ns + 1_000_000_000
            self._later(self.link.network_ok, self._checked)
        elif phase == E.Phase.ARMED and self.auto:
            try:
                self.app.start(self.goal, now_ns)
                log.info("driving toward %s (%s)", self.goal, ep.mode)
            except E.Refused as e:
                log.error("cannot start: %s", e)
                self._discard(now_ns, str(e))
        elif phase == E.Phase.STOPPED and self.auto:
            self._submit(self.app.review(keep=ep.uploadable))
        elif phase == E.Phase.REVIEWED and self.waiting_sha in self.link.results:
            answer = self.link.results[self.waiting_sha]
            self.answers.append(answer)
            log.info("upload answered: %s", answer)
            self.app.uploaded()
            self.finished += 1
        elif phase == E.Phase.DISCARDED and ep.claim_id:
            log.info("discarded: %s", ep.discard_reason)
            self._release(ep.claim_id)

    def _announce(self, ep: E.Episode) -> None:
        if ep.phase == E.Phase.STOPPED:
            log.info("stopped: %s after %.1f s%s", ep.stop_reason, (ep.ended_ns - ep.started_ns) / 1e9,
                     "" if self.auto else ("; review it: keep [REASON] or discard" if ep.uploadable
                                           else "; it cannot be uploaded: discard"))
        elif ep.phase == E.Phase.ARMED and not self.auto:
            log.info("checks passed; place the robot and `start X,Y` (the goal from here, metres)")
        else:
            log.info("episode %s", ep.phase)

    def _submit(self, recording: bytes | None) -> None:
        ep = self.app.ep
        if recording is None:
            return  # discarded: the next advance releases the claim
        self.waiting_sha = self.link.submit(ep.claim_id, recording)
        log.info("recording %s (%d bytes) in the outbox", self.waiting_sha[:12], len(recording))

    def _discard(self, now_ns: int, why: str) -> None:
        self.app.ep = E.Episode(E.Phase.DISCARDED, claim_id=self.app.ep.claim_id, discard_reason=why, ended_ns=now_ns)

    def _release(self, claim_id: str) -> None:
        self.app.ep = E.Episode(E.Phase.DISCARDED, discard_reason=self.app.ep.discard_reason)
        self.finished += 1
        self._later(lambda: self.link.release(claim_id), lambda _r: None)

    def _take_first(self, requests: list[dict[str, Any]]) -> None:
        usable = [r for r in requests if r["policy"] == "teleop" or r["policy"] in self.app.policies]
        if usable:
            self._claim(usable[0])

    def _claim(self, req: dict[str, Any]) -> None:
        def claim() -> dict[str, Any]:
            return self.link.claim(req["request_id"])

        def claimed(c: dict[str, Any]) -> None:
            log.info("claimed %s: %s", req["request_id"], req["task"])
            self.app.begin(req["request_id"], c["claim_id"], req["policy"], req["task"])
            self.next_try_ns = 0

        self._later(claim, claimed)

    def _checked(self, network_ok: bool) -> None:
        results = self.app.check(network_ok)
        for r in results:
            if not r.ok:
                log.warning("check %s failed: %s", r.name, r.message)

    def close(self) -> None:
        """Gives back a claim whose episode will not be recorded now (stopped before its review), so
        that another robot may take it at once rather than when its lease runs out."""
        self.bus.shutdown(wait=False, cancel_futures=True)
        ep = self.app.ep
        if ep.claim_id and ep.phase in (E.Phase.CHECKS, E.Phase.ARMED, E.Phase.DRIVING, E.Phase.STOPPED):
            log.info("giving back claim %s (episode %s)", ep.claim_id, ep.phase)
            self.link.release(ep.claim_id)


def _print_requests(requests: list[dict[str, Any]]) -> None:
    for r in requests:
        print(f"{r['request_id']}  {r['policy']}  {r['free']} free  {r['task']}", flush=True)
    if not requests:
        print("no requests for this user now", flush=True)


def _no_request(rid: str) -> dict[str, Any]:
    raise FleetError("not_found", f"no free request {rid!r} for this user; `requests` lists them")


def _pair(text: str) -> tuple[float, float]:
    try:
        a, b = text.split(",")
        return float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not X,Y in metres (x ahead, y left)") from None


def _hostport(spec: str, default_port: int) -> tuple[str, int]:
    _, _, rest = spec.partition(":")
    host, _, port = rest.partition(":")
    return host or "127.0.0.1", int(port or default_port)


def _udp(text: str) -> str:
    """udp:HOST:PORT (HOST and PORT may be left out: 127.0.0.1, the option's port)."""
    kind, _, rest = text.partition(":")
    port = rest.rpartition(":")[2] if ":" in rest else ""
    if kind != "udp" or not (port == "" or (port.isdigit() and 0 < int(port) < 65536)):
        raise argparse.ArgumentTypeError(f"{text!r}: give udp:HOST:PORT, e.g. udp:0.0.0.0:5005")
    return text


def _pose(text: str) -> str:
    if text in ("bus", "none"):
        return text
    try:
        return _udp(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"{text!r}: give udp:HOST:PORT, bus or none") from None


def _hz(text: str) -> float:
    try:
        hz = float(text)
    except ValueError:
        hz = 0.0
    if not 0.5 <= hz <= 100:
        raise argparse.ArgumentTypeError(f"{text!r}: give a rate from 0.5 to 100 (Hz)")
    return hz


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m robots.real", description=__doc__.split("\n\n")[0])
    p.add_argument("--port", required=True, help="the robot's serial port, e.g. /dev/ttyUSB0")
    p.add_argument("--user", required=True)
    p.add_argument("--password-file", required=True, type=Path, help="a file holding the worker's password")
    p.add_argument("--site-id", required=True, help="the site's id (site.json); it salts the bus key")
    p.add_argument("--endpoint", action="append",
                   help="router endpoint(s); default: --bus-config's, else tcp/127.0.0.1:7447")
    p.add_argument("--bus-config", type=Path,
                   help="a BusConfig JSON (`fleet certs robot`): endpoints and TLS (root_ca, cert, key; relative "
                   "paths are relative to the file); the user and bus key are --user's and --password-file's")
    p.add_argument("--robot", default="r1", help="this robot's name")
    p.add_argument("--camera", help="device index or video file")
    p.add_argument("--pose", default="udp:127.0.0.1:5005", type=_pose,
                   help="visual tracking: udp:HOST:PORT, bus, or none (wheel odometry only)")
    p.add_argument("--controller", default="udp:127.0.0.1:5006", type=_udp,
                   help="the remote control: udp:HOST:PORT")
    p.add_argument("--operator", type=Path, help="a scripted operator (JSON) instead of the controller")
    p.add_argument("--policy-dir", type=Path, help="policies as <version>.onnx (+ <version>.backbone.onnx)")
    p.add_argument("--waypoints", action=argparse.BooleanOptionalAction,
                   help="policies that read the floor boundary drive toward waypoints from the robot's own map "
                        "(contracts.policy.waypoints; the camera must match the simulator's the backbone learned), "
                        "or straight at the goal; default: as each policy was trained (its metadata's obs_toward)")
    p.add_argument("--outbox", type=Path, help="durable upload queue; default ~/.openbot-fleet/outbox/USER-ROBOT")
    p.add_argument("--goal", type=_pair, default=(3.0, 0.0), help="X,Y of the goal from the start, metres")
    p.add_argument("--auto", action="store_true", help="claim the first request, keep every uploadable episode")
    p.add_argument("--episodes", type=int, help="exit after this many episodes")
    p.add_argument("--hz", type=_hz, default=10.0, help="control steps per second (default %(default)s)")
    p.add_argument("--std-bound", type=float, default=0.5, help="position std (m) past which tracking is lost")
    p.add_argument("--log-level", default="INFO")
    return p.parse_args(argv)


def load_policies(folder: Path | None, waypoints: bool | None = None) -> dict[str, PolicyDriver]:
    """<version>.onnx of `folder` as drivers, toward waypoints as each was trained, or as `waypoints`
    says for those that read the floor boundary."""
    if folder is None:
        return {}
    out = {}
    for f in sorted(folder.glob("*.onnx")):
        if f.name.endswith(".backbone.onnx"):
            continue
        version = f.stem
        backbone = folder / f"{version}.backbone.onnx"
        runner = PolicyRunner(f)
        try:
            guide = ObsSpec.from_metadata(runner.metadata).guided_where_it_can(waypoints)
        except ValueError:
            guide = waypoints  # a model without the metadata: PolicyDriver refuses it, saying what it lacks
        out[version] = PolicyDriver(runner, version, PolicyRunner(backbone) if backbone.exists() else None,
                                    waypoints=guide)
    return out


def bus_config(args: argparse.Namespace, password: str) -> BusConfig:
    """--bus-config's endpoints, mode and TLS (or plain TCP without it), as --user with the worker's bus key."""
    base = BusConfig.load(args.bus_config) if args.bus_config else BusConfig()
    if args.bus_config and base.user not in (None, args.user):
        log.warning("%s names user %r; this robot logs in as --user %r", args.bus_config, base.user, args.user)
    endpoints = args.endpoint or (base.endpoints if args.bus_config else ["tcp/127.0.0.1:7447"])
    if base.tls is None and any(e.startswith("tls/") for e in endpoints):
        raise FleetError("bad_config", f"{', '.join(endpoints)} is TLS: give --bus-config with the site CA and this "
                         "robot's certificate (see `fleet certs robot`)")
    return dataclasses.replace(base, endpoints=list(endpoints), user=args.user,
                               password=bus_key(args.site_id, args.user, password))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        password = args.password_file.read_text().strip()
    except OSError as e:
        log.error("cannot read the password file: %s", e)
        return 2
    try:
        cfg = bus_config(args, password)
    except FleetError as e:
        log.error("%s", e)
        return 2
    outbox = args.outbox or Path.home() / ".openbot-fleet" / "outbox" / f"{args.user}-{args.robot}"
    # What bad input can break is opened before any thread starts: an error then is a message and exit 2.
    pose: PoseSource | None = None
    try:
        if args.pose.startswith("udp:"):
            pose = UdpPoseSource(*_hostport(args.pose, 5005))
        operator: Operator = ScriptedOperator.load(args.operator) if args.operator else \
            UdpController(*_hostport(args.controller, 5006))
        camera: Camera | None = None
        if args.camera is not None:
            camera = OpenCvCamera(int(args.camera) if args.camera.isdigit() else args.camera)
        policies = load_policies(args.policy_dir, args.waypoints)
    except (OSError, ValueError, FleetError) as e:
        log.error("%s", e)
        return 2
    serial = SerialLink(args.port).start()
    link = FleetLink(cfg, args.user, args.robot, outbox).start()
    if args.pose == "bus":
        log.info("waiting for the bus: the visual poses come over it")
        while not link.wait_ready(5):
            log.info("still waiting for the router at %s", ", ".join(cfg.endpoints))
        assert link.session is not None
        pose = BusPoseSource(link.session, args.user, args.robot)
    app = RobotApp(args.user, args.robot, SerialBody(serial), operator, pose, camera, policies,
                   PoseEKF(std_bound_m=args.std_bound))
    shell = Shell(app, link, args.goal, args.auto, args.episodes)
    stop = threading.Event()
    if not args.auto:
        shell.read_console(stop)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if not serial.wait_connected(10):
        log.warning("the robot on %s has not answered yet; still trying", args.port)
    period = 1.0 / args.hz
    next_t = time.monotonic()
    try:
        while not stop.is_set() and not shell.done():
            now = time.time_ns()
            app.tick(now)
            shell.advance(now)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()  # fell behind: run on, never burst to catch up
            stop.wait(max(0.0, delay))
    finally:
        serial.close()  # stops the motors first
        shell.close()
        for thing in (pose, camera, operator):
            close = getattr(thing, "close", None)
            if close is not None:
                close()
        link.close()
        stop.set()
    return 0


if __name__ == "__main__":
    exit_process(main())
