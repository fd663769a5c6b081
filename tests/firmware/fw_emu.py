"""Drive the real firmware ELF in the simavr harness (firmware/emu/obemu.c).

`Emulator` starts `obemu`, opens its pseudo-terminal with pyserial exactly as a
host would open the robot's USB serial port, and offers the harness's control
channel (stdin/stdout) to change the simulated hardware while it runs.
"""

from __future__ import annotations

import contextlib
import queue
import re
import shutil
import subprocess
import threading
import time
from pathlib import Path

import serial

REPO = Path(__file__).resolve().parents[2]
FIRMWARE = REPO / "firmware"
BUILD = FIRMWARE / "build"
ELF = BUILD / "openbot_fleet.elf"
OBEMU = BUILD / "obemu"
SIMAVR_HEADER = Path("/usr/include/simavr/sim_avr.h")


def missing_tools() -> str | None:
    """Why the emulator cannot be built here, or None when it can."""
    if shutil.which("avr-gcc") is None:
        return "avr-gcc not installed (apt-get install gcc-avr avr-libc)"
    if not SIMAVR_HEADER.exists():
        return "simavr headers not installed (apt-get install libsimavr-dev simavr)"
    if shutil.which("make") is None:
        return "make not installed"
    return None


def build_or_skip() -> None:
    """Build, or skip the calling test (a fixture's) with the reason where the toolchain is missing."""
    import pytest

    reason = missing_tools()
    if reason:
        pytest.skip(f"emulator tests need the AVR toolchain and simavr: {reason}")
    build()


def build() -> None:
    """Build the ELF and the harness (make is incremental: cheap when done)."""
    proc = subprocess.run(["make", "-C", str(FIRMWARE), "all"], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise RuntimeError(f"make -C firmware all failed:\n{proc.stdout}\n{proc.stderr}")


STATE_RE = re.compile(r"(\w+)=(\S+)")


class Emulator:
    """One firmware instance in simavr, reachable over a pty."""

    def __init__(self, *args: str, timeout: float = 10.0):
        self.timeout = timeout
        self.proc = subprocess.Popen(
            [str(OBEMU), *args, str(ELF)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        self._ctl: queue.Queue[str] = queue.Queue()
        self._lines: queue.Queue[str] = queue.Queue()
        self._stop = threading.Event()
        self.stderr_lines: list[str] = []
        self.port: serial.Serial | None = None
        threading.Thread(target=self._pump_stdout, daemon=True).start()
        threading.Thread(target=self._pump_stderr, daemon=True).start()
        try:
            first = self._ctl_reply()
            if not first.startswith("pty "):
                raise RuntimeError(f"obemu did not announce its pty: {first!r}")
            self.pty = first.split(" ", 1)[1]
            self.port = serial.Serial(self.pty, 115200, timeout=0.05)
        except BaseException:
            self.close()
            raise
        threading.Thread(target=self._pump_serial, daemon=True).start()

    # ----------------------------------------------------------- plumbing
    def _pump_stdout(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._ctl.put(line.rstrip("\n"))
        self._ctl.put("<eof>")

    def _pump_stderr(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr_lines.append(line.rstrip("\n"))

    def _pump_serial(self) -> None:
        buf = b""
        while not self._stop.is_set():
            try:
                assert self.port is not None
                chunk = self.port.read(256)
            except (serial.SerialException, OSError, TypeError, AttributeError):
                return
            if not chunk:
                continue
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for raw in lines:
                self._lines.put(raw.rstrip(b"\r").decode("ascii", "replace"))

    def _ctl_reply(self) -> str:
        try:
            reply = self._ctl.get(timeout=self.timeout)
        except queue.Empty:
            raise TimeoutError(f"obemu did not answer; stderr: {self.stderr_lines[-5:]}") from None
        if reply == "<eof>":
            raise RuntimeError(f"obemu exited; stderr: {self.stderr_lines[-5:]}")
        return reply

    # ------------------------------------------------------------ control
    def ctl(self, command: str) -> str:
        """Send one harness command ("sonar 25", "bump lf", ...); return its answer."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        reply = self._ctl_reply()
        if reply.startswith("err"):
            raise RuntimeError(f"obemu refused {command!r}: {reply}")
        return reply

    def state(self) -> dict[str, str]:
        """The simulated hardware as the harness sees it (pins, duties, time)."""
        reply = self.ctl("state")
        assert reply.startswith("state "), reply
        return dict(STATE_RE.findall(reply))

    def sim_ms(self) -> float:
        return float(self.state()["ms"])

    # ------------------------------------------------------------- serial
    def send(self, data: str | bytes) -> None:
        assert self.port is not None
        self.port.write(data.encode("ascii") if isinstance(data, str) else data)
        self.port.flush()

    def clear_lines(self) -> None:
        with contextlib.suppress(queue.Empty):
            while True:
                self._lines.get_nowait()

    def wait_line(self, match, timeout: float | None = None) -> str:
        """Next line from the robot that matches (a prefix string or a predicate)."""
        pred = (lambda s: s.startswith(match)) if isinstance(match, str) else match
        deadline = time.monotonic() + (timeout or self.timeout)
        seen: list[str] = []
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no line matching {match!r}; last lines: {seen[-10:]}")
            try:
                line = self._lines.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            seen.append(line)
            if pred(line):
                return line

    def lines_for(self, seconds: float) -> list[str]:
        """Everything the robot says during the next `seconds`."""
        out = []
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            with contextlib.suppress(queue.Empty):
                out.append(self._lines.get(timeout=min(left, 0.1)))
        return out

    def wait_state(self, pred, timeout: float | None = None, interval: float = 0.01) -> dict[str, str]:
        deadline = time.monotonic() + (timeout or self.timeout)
        last = {}
        while time.monotonic() < deadline:
            last = self.state()
            if pred(last):
                return last
            time.sleep(interval)
        raise TimeoutError(f"state never matched; last: {last}")

    def reboot(self) -> None:
        """Reset the MCU (like a Nano's DTR reset when the port opens) and wait for "r"."""
        self.clear_lines()
        self.ctl("reset")
        self.wait_line(lambda s: s == "r")

    # ----------------------------------------------------------- teardown
    def close(self) -> None:
        self._stop.set()
        if self.proc.poll() is None:
            with contextlib.suppress(Exception):
                assert self.proc.stdin is not None
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=3)
        if self.port is not None:
            with contextlib.suppress(Exception):
                self.port.close()
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            with contextlib.suppress(Exception):
                if stream:
                    stream.close()


def pair(value: str) -> tuple[float, float]:
    a, b = value.split(",")
    return float(a), float(b)


def wheel(line: str) -> tuple[float, float]:
    """Parse a `w<l>,<r>` report."""
    return pair(line[1:])


__all__ = ["BUILD", "ELF", "OBEMU", "Emulator", "build", "build_or_skip", "missing_tools", "pair", "wheel"]
