"""The worker's remote control over UDP: a gamepad or keyboard bridge on the phone or laptop sends
JSON datagrams `{"deadman": bool, "left": -1..1, "right": -1..1, "stop": bool, "discard": bool}`
at 10 Hz or more. Silence for `stale_s` means the controller link is lost: not alive, so the app
stops an automatic drive at once (the dead-man rule) and a teleop drive too."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time

from robots.app.episode import OperatorInput


class UdpController:
    def __init__(self, host: str = "127.0.0.1", port: int = 5006, stale_s: float = 0.5):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.stale_ns = int(stale_s * 1e9)
        self._lock = threading.Lock()
        self._last: tuple[int, OperatorInput] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="controller-udp", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(4096)
                d = json.loads(data)
                inp = OperatorInput(True, bool(d.get("deadman", False)), float(d.get("left", 0.0)),
                                    float(d.get("right", 0.0)), bool(d.get("stop", False)),
                                    bool(d.get("discard", False)))
            except TimeoutError:
                continue
            except OSError:
                return
            except (ValueError, TypeError, AttributeError):
                continue  # a malformed datagram is no input; silence soon reads as a lost controller
            with self._lock:
                self._last = (time.monotonic_ns(), inp)

    def read(self, now_ns: int) -> OperatorInput:
        with self._lock:
            last = self._last
        if last is None or time.monotonic_ns() - last[0] > self.stale_ns:
            return OperatorInput(alive=False)
        return last[1]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        with contextlib.suppress(OSError):
            self.sock.close()
