"""Sources of the phone's visual tracking (ARCore or another VIO) for the EKF.

The tracker runs on the phone (or beside the companion computer) and sends one message per pose:
JSON or msgpack `{"t_ns": int?, "x", "y", "yaw" | "q": [x, y, z, w], "z"?, "tracking"?, "gyro_z"?}`
in its floor frame (x, y on the floor, z up). Over UDP (one datagram each), or on the bus under
the worker's own key space `fleet/user/<user>/robot/<robot>/vio` (the router lets only them write it).
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
import threading
import time
from typing import Any

import msgpack
import zenoh

from bus import keys
from robots.app.interfaces import PoseSample


def decode_pose(data: bytes, now_ns: int) -> PoseSample | None:
    """A pose message as a sample; None for anything malformed (logged by the caller's counter)."""
    try:
        d: Any = json.loads(data) if data[:1] == b"{" else msgpack.unpackb(data, raw=False)
        if "q" in d:
            qx, qy, qz, qw = (float(v) for v in d["q"])
            yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        else:
            yaw = float(d["yaw"])
        s = PoseSample(int(d.get("t_ns", now_ns)), float(d["x"]), float(d["y"]), yaw, float(d.get("z", 0.0)),
                       bool(d.get("tracking", True)),
                       None if d.get("gyro_z") is None else float(d["gyro_z"]))
    except (ValueError, KeyError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError):
        return None
    return s if all(math.isfinite(v) for v in (s.x, s.y, s.yaw, s.z)) else None


class _Latest:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sample: PoseSample | None = None
        self.received = 0
        self.malformed = 0

    def offer(self, data: bytes) -> None:
        s = decode_pose(data, time.time_ns())
        with self._lock:
            if s is None:
                self.malformed += 1
                return
            self.received += 1
            self._sample = s

    def latest(self) -> PoseSample | None:
        with self._lock:
            s, self._sample = self._sample, None
            return s


class UdpPoseSource(_Latest):
    def __init__(self, host: str = "127.0.0.1", port: int = 5005):
        super().__init__()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.address = self.sock.getsockname()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vio-udp", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            self.offer(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        with contextlib.suppress(OSError):
            self.sock.close()


def vio_key(user: str, robot: str) -> str:
    return keys.user(user, "robot", robot, "vio")


class BusPoseSource(_Latest):
    """Poses published on the bus by the worker's tracker (their own key space)."""

    def __init__(self, session: zenoh.Session, user: str, robot: str):
        super().__init__()
        self._sub = session.declare_subscriber(vio_key(user, robot), lambda s: self.offer(s.payload.to_bytes()))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()
