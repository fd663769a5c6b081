"""The emulated robot behind a pluggable cable.

`fw_emu.Emulator` opens the harness's pty itself and reads it; here its reader is stopped and the
bytes are relayed to a fresh pty behind a stable path (like /dev/serial/by-id/...), so the code
under test opens the robot as a real host would, and a test can pull the cable (the path vanishes
and the open port hangs up) and plug it back in (a new pty behind the same path).
"""

from __future__ import annotations

import contextlib
import os
import pty
import select
import threading
import time
import tty
from pathlib import Path

from fw_emu import Emulator


class CabledRobot:
    def __init__(self, path: Path, *emu_args: str):
        self.path = Path(path)
        self.emu = Emulator(*emu_args)
        self.emu._stop.set()  # stop its serial reader: the relay owns the harness's pty now
        time.sleep(0.2)
        self._fds: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.plug()
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def plug(self) -> None:
        master, slave = pty.openpty()
        tty.setraw(slave)  # no echo of the robot's lines back into it before the host opens the port
        with self._lock:
            self._fds = (master, slave)
        tmp = self.path.with_suffix(".tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.path)

    def pull(self) -> None:
        with self._lock:
            fds, self._fds = self._fds, None
        self.path.unlink(missing_ok=True)
        if fds:
            for fd in fds:
                os.close(fd)

    def _relay(self) -> None:
        port = self.emu.port
        assert port is not None
        while not self._stop.is_set():
            with self._lock:
                master = self._fds[0] if self._fds else None
            data = port.read(256)  # 50 ms timeout
            if master is None:
                continue
            try:
                if data:
                    os.write(master, data)
                while select.select([master], [], [], 0)[0]:
                    chunk = os.read(master, 256)
                    if not chunk:
                        break
                    port.write(chunk)
            except OSError:
                continue  # the host closed its end, or we pulled the cable meanwhile

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.pull()
        self.emu.close()
