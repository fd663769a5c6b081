"""python -m robots.sim: many simulated robots in one process, each its worker's robot on the bus.

    python -m robots.sim --data DATA --workers FILE --robots-per-user K [--seed S] [--max-episodes N] [--camera]

FILE is JSON {user: password}; robot k of user u is `u-r<k>`, its outbox DATA/robots/u/u-r<k>/outbox.
The site (site id, router endpoint) is read from DATA/site.json unless --site-id/--endpoint say otherwise.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import signal
import sys
import threading
import time
from pathlib import Path

from fleet.errors import FleetError
from fleet.session import BusConfig, bus_key
from fleet.site import Site
from robots.app.fleet_link import FleetLink
from robots.sim.drive import SimDrive
from robots.sim.models import Models
from robots.sim.robot import SimRobot
from robots.sim.stepper import Stepper
from robots.sim.world import FIELD_GAPS, WorldPlan
from sim.gaps import Gaps

log = logging.getLogger("robots.sim")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m robots.sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, type=Path, help="the site's data folder (site.json; outboxes go here)")
    p.add_argument("--workers", required=True, type=Path, help="JSON {user: password}")
    p.add_argument("--robots-per-user", type=int, default=1)
    p.add_argument("--seed", type=int, default=0, help="episodes are deterministic by (seed, robot, episode)")
    p.add_argument("--max-episodes", type=int, help="each robot stops after this many recordings, once uploaded")
    p.add_argument("--camera", action="store_true", help="record camera JPEGs (costs ~1-2 ms per frame)")
    p.add_argument("--speed", type=float, default=0.0,
                   help="sim seconds per real second, each robot (a cap); 0 (default): as fast as the CPU allows")
    p.add_argument("--max-duration", type=float, default=120.0, help="an episode's timeout, sim seconds")
    p.add_argument("--split", choices=("eval", "train"), default="eval", help="world seeds (default: unseen layouts)")
    p.add_argument("--no-gaps", action="store_true", help="an ideal robot: no actuation, tracking or sensor noise")
    p.add_argument("--std-bound", type=float, default=0.5, help="position std (m) past which tracking is lost")
    p.add_argument("--site-id", help="default: DATA/site.json")
    p.add_argument("--endpoint", action="append", help="router endpoint(s); default: DATA/site.json")
    p.add_argument("--log-level", default="INFO")
    return p.parse_args(argv)


def bus_of(args: argparse.Namespace) -> tuple[str, list[str]]:
    if args.site_id and args.endpoint:
        return args.site_id, args.endpoint
    cfg = Site(args.data).config()
    return args.site_id or str(cfg["site_id"]), args.endpoint or [str(cfg["endpoint"])]


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(threadName)s %(levelname)s %(message)s")
    try:
        workers = json.loads(args.workers.read_text())
        if not isinstance(workers, dict) or not all(isinstance(v, str) for v in workers.values()):
            raise ValueError("expected {user: password}")
        site_id, endpoints = bus_of(args)
    except (OSError, ValueError, FleetError) as e:
        log.error("%s", e)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    plan = WorldPlan(split=args.split, gaps=Gaps() if args.no_gaps else FIELD_GAPS)
    models = Models(args.data / "robots" / "models")
    stepper = Stepper(args.speed)
    robots: list[SimRobot] = []
    for user, password in sorted(workers.items()):
        cfg = BusConfig(endpoints=endpoints, user=user, password=bus_key(site_id, user, password))
        for k in range(args.robots_per_user):
            name = f"{user}-r{k}"
            link = FleetLink(cfg, user, name, args.data / "robots" / user / name / "outbox").start()
            drive = SimDrive(user, name, len(robots), args.seed, plan, args.camera, args.max_duration, args.std_bound)
            robots.append(SimRobot(drive, link, models, stepper, args.max_episodes))
    log.info("%d robots of %d users on %s; pid %d", len(robots), len(workers), ", ".join(endpoints), os.getpid())
    t0, cpu0 = time.monotonic(), time.process_time()
    for r in robots:
        r.start(stop)
    try:
        while not stop.is_set():
            if all(r.done and not r.link.outbox.pending() for r in robots):
                break
            stop.wait(1.0)
    finally:
        stop.set()
        stepper.close()
        for r in robots:
            r.join(10)
        models.close()
        for r in robots:
            r.link.close()
            r.drive.close()
    wall, cpu = time.monotonic() - t0, time.process_time() - cpu0
    episodes = sum(len(r.submitted) for r in robots)
    steps = sum(r.drive.steps for r in robots)
    pending = sum(len(r.link.outbox.pending()) for r in robots)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    log.info("done: %d recordings (%d steps, %.0f sim s) in %.1f s wall, %.1f s CPU, %.0f steps/s; "
             "%d still in outboxes; max RSS %.0f MB, %d threads", episodes, steps, steps / 10, wall, cpu,
             steps / max(wall, 1e-9), pending, rss_mb, threading.active_count())
    return 0


if __name__ == "__main__":
    sys.exit(main())
