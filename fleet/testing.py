"""Helpers for tests and benchmarks: a whole site in a temporary folder, synthetic recordings."""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from bus import client, keys
from bus.recording import EpisodeMeta, RecordingWriter, jpeg_msg, pose_msg
from bus.session import BusConfig, bus_key, open_session
from bus.site import Site
from fleet.launcher import core_processes


def wait_until(pred: Callable[[], Any], timeout: float = 30.0, what: str = "condition",
               interval: float = 0.2) -> Any:
    """pred()'s first truthy value, polled every `interval` s; AssertionError naming `what` after `timeout`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(interval)
    raise AssertionError(f"timed out waiting for {what}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def synthetic_recording(user: str, claim_id: str, request_id: str, *, robot: str = "r1", steps: int = 10,
                        frame_bytes: int = 1000, start_goal_m: float = 3.0, stop_reason: str = "goal_reached",
                        picked_up: bool = False, seed: int = 0, mode: str = "teleop",
                        policy_version: str = "") -> bytes:
    """A recording of a straight drive toward a goal `start_goal_m` ahead (random image bytes)."""
    rng = random.Random(seed)
    w = RecordingWriter()
    t0 = 1_700_000_000_000_000_000 + seed * 1_000_000_000
    dt = 100_000_000  # 10 Hz
    w.add("/goal", t0, pose_msg(t0, start_goal_m, 0.0, 0.0))
    for i in range(steps):
        t = t0 + i * dt
        x = start_goal_m * i / max(1, steps)
        w.add("/camera/image", t, jpeg_msg(t, rng.randbytes(frame_bytes)))
        w.add("/pose", t, pose_msg(t, x, 0.0, 0.0))
        w.add("/controls", t, {"timestamp": {"sec": t // 10**9, "nsec": t % 10**9}, "left": 0.5, "right": 0.5})
    meta = EpisodeMeta(request_id=request_id, claim_id=claim_id, user=user, robot=robot, mode=mode,
                       policy_version=policy_version, task="drive to the goal", stop_reason=stop_reason,
                       start_goal_m=start_goal_m, picked_up=picked_up, steps=steps, started_ns=t0,
                       ended_ns=t0 + steps * dt)
    return w.finish(meta)


class LoggedProcess:
    """`python <argv>` as a test starts a service or a robot process: stdout and stderr in `log`."""

    def __init__(self, log: Path, argv: list[str]):
        self.log = log
        with open(log, "w") as f:  # the child keeps its own copy of the descriptor
            self.proc = subprocess.Popen([sys.executable, *argv], stdout=f, stderr=subprocess.STDOUT)

    def text(self) -> str:
        return self.log.read_text()

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30) -> int:
        """Signal it (unless it has ended) and wait; its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout)


def dashboard_url(data: Path) -> str:
    """Where a site's dashboard serves (it writes the address it got, the port asked for or a free one)."""
    return str(json.loads(Site(Path(data)).dashboard_path.read_text())["url"])


def dashboard_view(url: str) -> dict[str, Any] | None:
    """The dashboard's view snapshot, as its page reads it; None while it does not serve (starting,
    or restarted by its watchdog: bus.watchdog)."""
    try:
        with urllib.request.urlopen(url + "api/view", timeout=5) as r:
            return json.loads(r.read())
    except OSError:
        return None


def site_trouble(data: Path, lines: int = 30) -> str:
    """The last warnings, errors and Rust panics in a site's logs, each with its log's name: for a
    test's failure message."""
    found = [f"{log.stem}: {line}" for log in sorted((Path(data) / "logs").glob("*.log"))
             for line in log.read_text(errors="replace").splitlines()
             if " WARNING " in line or " ERROR " in line or " panicked at " in line]
    return "\n".join(found[-lines:]) or "(nothing)"


class LocalSite:
    """`fleet up` in a subprocess on a free loopback port, as a user would start it."""

    def __init__(self, data: Path, port: int | None = None, restart: bool = False):
        self.data = Path(data)
        self.port = port or free_port()
        self.restart = restart
        self.proc: subprocess.Popen | None = None
        self.sessions: list[zenoh.Session] = []

    def __enter__(self) -> LocalSite:
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    @property
    def site(self) -> Site:
        return Site(self.data)

    def start(self, timeout: float = 60.0) -> None:
        argv = [sys.executable, "-m", "fleet.cli", "up", "--data", str(self.data), "--port", str(self.port)]
        if self.restart:
            argv.append("--restart")
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"fleet up exited: {self.proc.stdout.read() if self.proc.stdout else ''}")
            if (self.data / "site.json").exists() and self.online("gateway") and self._all_started():
                return
            time.sleep(0.2)
        raise TimeoutError("the site did not come up")

    def _all_started(self) -> bool:
        """`fleet up` has started each of its processes (the gateway can be online before the last is)."""
        try:
            started = set(self.pids())
        except (OSError, ValueError):
            return False
        return {p.name for p in core_processes(self.site)} <= started

    def online(self, service: str) -> bool:
        try:
            s = self.admin()
        except Exception:
            return False
        return any(r.ok for r in s.liveliness().get(keys.live("service", service), timeout=1))

    def stop(self) -> None:
        for s in self.sessions:
            s.close()
        self.sessions.clear()
        self.__dict__.pop("_admin", None)  # closed with the rest: a restart opens a new one
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def pids(self) -> dict[str, int]:
        return json.loads(self.site.pids_path.read_text())

    def kill(self, service: str) -> int:
        pid = self.pids()[service]
        os.kill(pid, signal.SIGKILL)
        return pid

    def _open(self, cfg: BusConfig) -> zenoh.Session:
        s = open_session(cfg)
        self.sessions.append(s)
        return s

    def admin(self) -> zenoh.Session:
        if not hasattr(self, "_admin"):
            self._admin = self._open(self.site.bus("admin"))
        return self._admin

    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def user_config(self, user: str, password: str) -> BusConfig:
        return BusConfig(endpoints=[self.endpoint()], user=user, password=bus_key(self.site.site_id, user, password))

    def add_user(self, user: str, password: str) -> zenoh.Session:
        """Adds the user, waits for the router to let them in, and returns their session."""
        client.gateway(self.admin(), "user.add", {"name": user, "password": password}, timeout=5, retry_s=30)
        deadline = time.monotonic() + 15
        while True:
            try:
                s = self._open(self.user_config(user, password))
                client.as_user(s, user, "stats", timeout=2, retry_s=5)
                return s
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)

    def gateway(self, command: str, body: dict[str, Any] | None = None, **kw: Any) -> Any:
        return client.gateway(self.admin(), command, body, **{"timeout": 5.0, "retry_s": 30, **kw})


def tiny_policy_onnx(obs_dim: int = 4, scale: float = 0.5) -> tuple[bytes, dict[str, Any]]:
    """A small valid ONNX model `wheels = tanh(scale * obs[:, :2])` and its spec, for registry tests."""
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("Slice", ["obs", "starts", "ends", "axes"], ["first2"]),
         helper.make_node("Mul", ["first2", "scale"], ["scaled"]),
         helper.make_node("Tanh", ["scaled"], ["wheels"])],
        "tiny_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", obs_dim])],
        [helper.make_tensor_value_info("wheels", TensorProto.FLOAT, ["N", 2])],
        [helper.make_tensor("starts", TensorProto.INT64, [1], [0]),
         helper.make_tensor("ends", TensorProto.INT64, [1], [2]),
         helper.make_tensor("axes", TensorProto.INT64, [1], [1]),
         helper.make_tensor("scale", TensorProto.FLOAT, [], [scale])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    spec = {"inputs": {"obs": {"shape": ["N", obs_dim], "dtype": "float32"}},
            "outputs": {"wheels": {"shape": ["N", 2], "dtype": "float32"}}}
    return model.SerializeToString(), spec
