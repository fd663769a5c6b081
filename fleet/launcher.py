"""`fleet up`: the router and each service as its own process, supervised, with logs in the data folder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bus.errors import FleetError
from bus.session import port_open, split_endpoint
from bus.site import Site
from bus.watchdog import DEAF_EXIT


@dataclass
class ProcessSpec:
    name: str
    argv: list[str]


@dataclass
class Running:
    spec: ProcessSpec
    proc: subprocess.Popen
    started: float = field(default_factory=time.monotonic)
    restarts: int = 0


def python_module(name: str, module: str, site: Site, *extra: str) -> ProcessSpec:
    return ProcessSpec(name, [sys.executable, "-m", module, "--data", str(site.data), *extra])


def core_processes(site: Site) -> list[ProcessSpec]:
    """The router first, then the services; later parts of the system add theirs here."""
    return [
        python_module("router", "fleet.router", site),
        python_module("gateway", "services.fleet_gateway", site),
        python_module("registry", "services.registry", site),
        python_module("dashboard", "services.dashboard", site),
    ]


def tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except FileNotFoundError:
        return "(no log)"


class Supervisor:
    def __init__(self, site: Site, specs: list[ProcessSpec], restart: bool = False,
                 say: Callable[[str], None] = print):
        self.site = site
        self.specs = specs
        self.restart = restart
        self.say = say
        self.running: dict[str, Running] = {}
        self.failed: list[str] = []

    def endpoint(self) -> tuple[str, int]:
        _, host, port = split_endpoint(self.site.config()["endpoint"])
        return host, int(port)

    def start(self) -> None:
        host, port = self.endpoint()
        if port_open(host, port):
            raise FleetError("port_in_use", f"{host}:{port} is already taken (another `fleet up`?); "
                             "stop it, or pick another port with --port")
        (self.site.data / "logs").mkdir(parents=True, exist_ok=True)
        self.site.dashboard_path.unlink(missing_ok=True)  # a last run's: dashboard_url waits for this one's
        for spec in self.specs:
            self._spawn(spec)
            if spec.name == "router":
                self._wait_for_router(host, port)

    def launch(self, spec: ProcessSpec) -> None:
        """Starts one more process under supervision (e.g. once the users it needs exist)."""
        self.specs.append(spec)
        self._spawn(spec)

    def _spawn(self, spec: ProcessSpec, restarts: int = 0) -> None:
        log = open(self.site.log_path(spec.name), "ab")  # noqa: SIM115 - the child keeps it
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        # A session of its own: Ctrl-C reaches only `fleet up`, which stops the children in order.
        proc = subprocess.Popen(spec.argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=env, start_new_session=True)
        log.close()
        self.running[spec.name] = Running(spec, proc, restarts=restarts)
        self._write_pids()

    def _write_pids(self) -> None:
        """<data>/run/pids.json: which process is which, for operators and tests."""
        path = self.site.pids_path
        path.parent.mkdir(exist_ok=True)
        # whole or not at all: a reader never sees it half written
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({n: r.proc.pid for n, r in self.running.items()}))
        tmp.replace(path)

    def _wait_for_router(self, host: str, port: int, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not port_open(host, port):
            r = self.running["router"]
            if r.proc.poll() is not None or time.monotonic() > deadline:
                raise FleetError("router_failed", "the router did not come up; its log says:\n"
                                 + tail(self.site.log_path("router")))
            time.sleep(0.1)

    def dashboard_url(self, timeout: float = 10.0) -> str | None:
        """The address this run's dashboard serves on, once it says (None: not within `timeout`)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                return str(json.loads(self.site.dashboard_path.read_text())["url"])
            except (OSError, ValueError, KeyError):
                time.sleep(0.1)
        return None

    def check(self) -> list[str]:
        """Reports each process that died and restarts it if asked (--restart, or its exit code
        DEAF_EXIT: bus.watchdog). Returns the names that died and stay down."""
        dead = []
        for name, r in list(self.running.items()):
            rc = r.proc.poll()
            if rc is None:
                continue
            self.say(f"!! {name} died with exit code {rc} after {time.monotonic() - r.started:.0f} s; "
                     f"last lines of {self.site.log_path(name)}:\n{tail(self.site.log_path(name))}")
            if self.restart or rc == DEAF_EXIT:
                self.say(f"!! restarting {name} (restart {r.restarts + 1})")
                self._spawn(r.spec, r.restarts + 1)
            else:
                dead.append(name)
                del self.running[name]
                self.failed.append(name)
        return dead

    def watch(self, stop: threading.Event, interval: float = 0.5) -> int:
        while not stop.wait(interval):
            if self.check():
                return 1
        return 0

    def stop_all(self, grace_s: float = 10.0) -> None:
        for r in reversed(list(self.running.values())):  # services first, the router last
            if r.proc.poll() is None:
                r.proc.send_signal(signal.SIGTERM)
            try:
                r.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.say(f"!! {r.spec.name} ignored SIGTERM for {grace_s:g} s; killing it")
                r.proc.kill()
                r.proc.wait()
        self.running.clear()
