"""python -m robots.sim: many simulated robots in one process, each its worker's robot on the bus.

    python -m robots.sim --data DATA --workers FILE --robots-per-user K [--seed S] [--max-episodes N] [--camera]
        [--only u1,u2] [--max-driving M] [--report FILE] [--bus-config FILE] [--perception sim|backbone]

FILE is JSON {user: password}; robot k of user u is `u-r<k>`, its outbox DATA/robots/u/u-r<k>/outbox.
The site (site id, router endpoint) is read from DATA/site.json unless --site-id/--endpoint say otherwise.
--bus-config FILE (a bus.session.BusConfig JSON, as `fleet certs robot` describes) gives the endpoints and TLS
(the site CA, this process's certificate and key) for every worker's session; each worker still logs in as
themselves (their bus key), whatever user and password the file holds. Relative paths in it are relative to it.
--perception backbone: in policy mode the control policy reads the floor boundary that the registry's live
perception version computes from the camera image at each step (the robot's full stack; the camera is on and
its frames are recorded, depth only with --camera); a new live version is used from the next episode on. The
default, sim, gives the policy the simulator's boundary (fast: no rendering).
The robots of one worker share one session (robots/sim/link.py). SIGTERM stops at once (episodes being
driven are discarded, recordings not yet uploaded stay in the outboxes); SIGUSR1 finishes: no new claims,
the episodes being driven are finished and uploaded, then the process exits.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import resource
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path

from bus.errors import FleetError
from bus.runner import exit_process
from bus.session import BusConfig, bus_key
from bus.site import Site
from contracts.policy.worlds import FIELD_GAPS, WorldPlan
from robots.app.fleet_link import UserBus
from robots.sim.drive import RigPool, SimDrive
from robots.sim.link import SimBusConfig
from robots.sim.models import Models, SharedRunners
from robots.sim.robot import SimRobot
from robots.sim.stepper import Slots, Stepper
from sim.gaps import Gaps

log = logging.getLogger("robots.sim")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m robots.sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, type=Path, help="the site's data folder (site.json; outboxes go here)")
    p.add_argument("--workers", required=True, type=Path, help="JSON {user: password}")
    p.add_argument("--robots-per-user", type=int, default=1)
    p.add_argument("--only", help="comma-separated users of FILE to run here (default: all of them)")
    p.add_argument("--max-driving", type=int, default=0,
                   help="robots of this process driving at once (0, default: no bound); the others wait their turn")
    p.add_argument("--models-per-worker", action="store_true",
                   help="each worker's robots fetch models over their own session (as phones would), not once per "
                        "process, into DATA/robots/<user>/models; the process loads one hash once")
    p.add_argument("--report", type=Path, help="at exit, write a JSON report: each robot's recordings and answers")
    p.add_argument("--seed", type=int, default=0, help="episodes are deterministic by (seed, robot, episode)")
    p.add_argument("--max-episodes", type=int, help="each robot stops after this many recordings, once uploaded")
    p.add_argument("--camera", action="store_true",
                   help="record camera JPEGs and depth (16UC1 mm), for the labeler (costs ~5 ms of CPU per frame)")
    p.add_argument("--perception", choices=("sim", "backbone"), default="sim",
                   help="the policy's floor boundary: the simulator's (default) or the live perception backbone's "
                        "on the camera image (~4 ms more per step: bench/sim_backbone.py)")
    p.add_argument("--speed", type=float, default=0.0,
                   help="sim seconds per real second, each robot (a cap); 0 (default): as fast as the CPU allows")
    p.add_argument("--max-duration", type=float, default=120.0, help="an episode's timeout, sim seconds")
    p.add_argument("--split", choices=("eval", "train"), default="eval", help="world seeds (default: unseen layouts)")
    p.add_argument("--no-gaps", action="store_true", help="an ideal robot: no actuation, tracking or sensor noise")
    p.add_argument("--waypoints", action=argparse.BooleanOptionalAction,
                   help="policy episodes drive toward waypoints from each robot's own map "
                        "(contracts.policy.waypoints), or straight at the goal; default: as each policy was "
                        "trained (its metadata's obs_toward)")
    p.add_argument("--std-bound", type=float, default=0.5, help="position std (m) past which tracking is lost")
    p.add_argument("--site-id", help="default: DATA/site.json")
    p.add_argument("--endpoint", action="append",
                   help="router endpoint(s); default: --bus-config's, else DATA/site.json")
    p.add_argument("--bus-config", type=Path,
                   help="a BusConfig JSON: endpoints and TLS (root_ca, cert, key) for every worker's session")
    p.add_argument("--log-level", default="INFO")
    return p.parse_args(argv)


def worker_config(base: BusConfig, cls: type[BusConfig], user: str, password: str, site_id: str) -> BusConfig:
    """`base`'s endpoints, mode and TLS with this worker's own user and bus key."""
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(BusConfig)}
    return cls(**{**fields, "user": user, "password": bus_key(site_id, user, password)})


def bus_of(args: argparse.Namespace) -> tuple[str, BusConfig]:
    """The site id and the bus config every worker's session starts from (their user and key filled in later)."""
    base = BusConfig.load(args.bus_config) if args.bus_config else None
    endpoints = args.endpoint or (base.endpoints if base else None)
    if args.site_id and endpoints:
        site_id = args.site_id
    else:
        cfg = Site(args.data).config()
        site_id, endpoints = args.site_id or str(cfg["site_id"]), endpoints or [str(cfg["endpoint"])]
    base = dataclasses.replace(base or BusConfig(), endpoints=list(endpoints))
    if base.tls is None and any(e.startswith("tls/") for e in endpoints):
        raise FleetError("bad_config", f"{', '.join(endpoints)} is TLS: give --bus-config with the site CA and a "
                         "certificate (see `fleet certs robot`)")
    return site_id, base


def write_report(path: Path, robots: list[SimRobot], process: dict) -> None:
    """What each robot put in its outbox, what the gateway answered, what is still queued, which models it had."""
    out = {"process": process, "robots": [{
        "user": r.drive.user, "robot": r.name, "submitted": r.submitted, "results": r.link.results,
        "pending": [i.sha for i in r.link.outbox.pending()], "models_loaded": r.models_loaded,
        "episodes_started": r.drive.episodes, "failed_checks": r.failed_checks} for r in robots]}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(out))
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(threadName)s %(levelname)s %(message)s")
    try:
        workers = json.loads(args.workers.read_text())
        if not isinstance(workers, dict) or not all(isinstance(v, str) for v in workers.values()):
            raise ValueError("expected {user: password}")
        if args.only:
            only = [u for u in args.only.split(",") if u]
            missing = sorted(set(only) - set(workers))
            if missing:
                raise ValueError(f"--only names users that {args.workers} lacks: {', '.join(missing)}")
            workers = {u: workers[u] for u in only}
        site_id, base = bus_of(args)
    except (OSError, ValueError, FleetError) as e:
        log.error("%s", e)
        return 2
    stop, finishing = threading.Event(), threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: finishing.set())
    plan = WorldPlan(split=args.split, gaps=Gaps() if args.no_gaps else FIELD_GAPS)
    backbone = args.perception == "backbone"
    shared_models = Models(args.data / "robots" / "models")
    shared_backbones = Models(args.data / "robots" / "models", kind="perception") if backbone else None
    loaded = SharedRunners()
    all_models = [m for m in (shared_models, shared_backbones) if m is not None]
    stepper = Stepper(args.speed)
    pool = RigPool()
    slots = Slots(args.max_driving) if args.max_driving > 0 else None
    robots: list[SimRobot] = []
    buses: list[UserBus] = []
    for user, password in sorted(workers.items()):
        cfg = worker_config(base, SimBusConfig, user, password, site_id)
        bus = UserBus(cfg, user)
        models, backbones = shared_models, shared_backbones
        if args.models_per_worker:
            models = Models(args.data / "robots" / user / "models", shared=loaded)
            backbones = Models(models.folder, kind="perception", shared=loaded) if backbone else None
            all_models += [m for m in (models, backbones) if m is not None]
        for k in range(args.robots_per_user):
            name = f"{user}-r{k}"
            link = bus.add(name, args.data / "robots" / user / name / "outbox")
            drive = SimDrive(user, name, len(robots), args.seed, plan, args.camera or backbone, args.max_duration,
                             args.std_bound, pool=pool, depth=args.camera,
                             waypoints=args.waypoints)
            robot = SimRobot(drive, link, models, stepper, args.max_episodes, slots, backbones)
            robot.finishing = finishing
            robots.append(robot)
        buses.append(bus.start())
    tls = f" (TLS, certificate {base.tls.cert})" if base.tls else ""
    log.info("%d robots of %d users on %s%s; policy features: %s; pid %d", len(robots), len(workers),
             ", ".join(base.endpoints), tls, "the live perception backbone" if backbone else "the simulator's boundary",
             os.getpid())
    t0, cpu0 = time.monotonic(), time.process_time()
    for r in robots:
        r.start(stop)
    try:
        while not stop.is_set():
            if all(not r.running for r in robots) and not any(b.pending() for b in buses):
                break
            stop.wait(1.0)
    finally:
        stop.set()
        stepper.close()
        for r in robots:
            r.join(10)
        for m in all_models:
            m.close()
        for b in buses:
            b.close()
        pool.close()
    wall, cpu = time.monotonic() - t0, time.process_time() - cpu0
    episodes = sum(len(r.submitted) for r in robots)
    steps = sum(r.drive.steps for r in robots)
    pending = sum(b.pending() for b in buses)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    log.info("done: %d recordings (%d steps, %.0f sim s) in %.1f s wall, %.1f s CPU, %.0f steps/s; "
             "%d still in outboxes; max RSS %.0f MB, %d threads, %d worlds; stepping %.1f s CPU", episodes, steps,
             steps / 10, wall, cpu, steps / max(wall, 1e-9), pending, rss_mb, threading.active_count(), pool.made,
             stepper.cpu_s)
    if args.report:
        write_report(args.report, robots, {"pid": os.getpid(), "wall_s": wall, "cpu_s": cpu, "max_rss_mb": rss_mb,
                                           "worlds": pool.made, "steps": steps, "stepper_cpu_s": stepper.cpu_s,
                                           "robot_threads_cpu_s": dict(sum((r.cpu_s for r in robots), Counter())),
                                           "upload_threads_cpu_s": sum(b.upload_cpu_s for b in buses),
                                           "requests_asked": sum(b.requests_asked for b in buses),
                                           "model_loads": sum(len(m.loaded_at) for m in all_models)})
    return 0


if __name__ == "__main__":
    exit_process(main())
