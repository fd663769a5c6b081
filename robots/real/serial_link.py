"""The robot's serial line (ARCHITECTURE.md, firmware/README.md): a pure codec and a threaded link.

The codec turns each robot line into a typed reading and each host command into its line. The link
owns the port: it reads lines into readings, feeds the firmware's heartbeat every 250 ms from its own
thread while the app loop is alive (a killed process or an app loop stalled for `app_watchdog_s`
stops beating, and the firmware stops the motors), and reopens the port with backoff when the cable
is pulled.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import serial

log = logging.getLogger(__name__)

BAUD = 115200
HEARTBEAT_PERIOD_S = 0.25
HEARTBEAT_TIMEOUT_MS = 750  # three missed beats stop the motors


# ---- readings (robot -> host) ------------------------------------------------------------------

@dataclass(frozen=True)
class Ready:
    """`r`: the MCU (re)booted; its settings are back to defaults."""


@dataclass(frozen=True)
class Features:
    body: str
    features: tuple[str, ...]


@dataclass(frozen=True)
class Voltage:
    volts: float


@dataclass(frozen=True)
class VoltageLimit:
    kind: str  # min | low | max
    volts: float


@dataclass(frozen=True)
class WheelRpm:
    left: float
    right: float


@dataclass(frozen=True)
class Ticks:
    left: int
    right: int


@dataclass(frozen=True)
class Sonar:
    cm: float  # 300: no echo


@dataclass(frozen=True)
class Bump:
    code: str  # lf rf cf bf af lb rb bb ??


@dataclass(frozen=True)
class LowBattery:
    low: bool


@dataclass(frozen=True)
class SafetyEvent:
    code: str  # hb: heartbeat expired; so: sonar stop; br: bump reset passed


Reading = Ready | Features | Voltage | VoltageLimit | WheelRpm | Ticks | Sonar | Bump | LowBattery | SafetyEvent

BUMP_CODES = frozenset({"lf", "rf", "cf", "bf", "af", "lb", "rb", "bb", "??"})


def _pair(s: str, kind: type) -> tuple:
    a, b = s.split(",")
    return kind(a), kind(b)


def parse_line(line: str) -> Reading | None:
    """One robot line (without its line end) as a reading; None for a line this host does not know
    (a newer firmware's extension, line noise). Never raises."""
    line = line.strip()
    if not line:
        return None
    head, rest = line[0], line[1:]
    try:
        if head == "r" and not rest:
            return Ready()
        if head == "f":
            parts = rest.split(":")
            return Features(parts[0], tuple(p for p in parts[1:] if p))
        if head == "v":
            for kind in ("min", "low", "max"):
                if rest.startswith(kind + ":"):
                    return VoltageLimit(kind, float(rest[len(kind) + 1:]))
            return Voltage(float(rest))
        if head == "w":
            return WheelRpm(*_pair(rest, float))
        if head == "t":
            return Ticks(*_pair(rest, int))
        if head == "s":
            return Sonar(float(rest))
        if head == "b" and rest in BUMP_CODES:
            return Bump(rest)
        if head == "u" and rest in ("0", "1"):
            return LowBattery(rest == "1")
        if head == "e" and rest:
            return SafetyEvent(rest)
    except ValueError:
        return None
    return None


# ---- commands (host -> robot) ------------------------------------------------------------------

def _clamp(v: int, lo: int, hi: int) -> int:
    return max(lo, min(hi, int(v)))


def motor(left: int, right: int) -> str:
    return f"c{_clamp(left, -255, 255)},{_clamp(right, -255, 255)}\n"


def heartbeat(timeout_ms: int = HEARTBEAT_TIMEOUT_MS) -> str:
    return f"h{_clamp(timeout_ms, 1, 60000)}\n"


def indicators(left: bool, right: bool) -> str:
    return f"i{int(left)},{int(right)}\n"


def leds(front: int, back: int) -> str:
    return f"l{_clamp(front, 0, 255)},{_clamp(back, 0, 255)}\n"


def interval(kind: str, ms: int) -> str:
    """Report interval (s sonar, v voltage, w odometry) or the bumper reset time (b)."""
    if kind not in "svwb" or len(kind) != 1:
        raise ValueError(f"no interval {kind!r}: use s, v, w or b")
    return f"{kind}{_clamp(ms, 0, 60000)}\n"


def status_led(color: str, on: bool) -> str:
    if color not in ("y", "g", "b"):
        raise ValueError(f"no status LED {color!r}: use y, g or b")
    return f"n{color},{int(on)}\n"


def features() -> str:
    return "f\n"


def brake_mode(brake: bool) -> str:
    return f"m{int(brake)}\n"


# ---- the robot as the host last heard it --------------------------------------------------------

@dataclass
class RobotState:
    connected: bool = False
    features: Features | None = None
    rpm: WheelRpm | None = None
    ticks: Ticks | None = None
    ticks_ns: int = 0  # monotonic time the last tick report arrived
    sonar_cm: float | None = None
    volts: float | None = None
    low_battery: bool = False
    bumps: list[Bump] = field(default_factory=list)  # since the app last took them
    events: list[SafetyEvent] = field(default_factory=list)
    reboots: int = 0
    reconnects: int = 0


@dataclass(frozen=True)
class LinkSettings:
    wheel_ms: int = 50  # odometry at 20 Hz for the EKF
    sonar_ms: int = 100
    voltage_ms: int = 1000
    bumper_ms: int = 750
    brake: bool = True  # a zero command brakes: the app's stops should stop


class SerialLink:
    """A robot on a serial port, with heartbeat and reconnect. Thread-safe; `close` stops the motors."""

    def __init__(self, port: str, settings: LinkSettings | None = None,
                 on_reading: Callable[[Reading], None] | None = None,
                 open_port: Callable[[str], serial.Serial] | None = None, app_watchdog_s: float = 0.75):
        self.port_name = port
        self.settings = settings or LinkSettings()
        self.on_reading = on_reading
        self._open_port = open_port or (lambda p: serial.Serial(p, BAUD, timeout=0.05, write_timeout=0.5))
        self._lock = threading.Lock()
        self._state = RobotState()
        self._port: serial.Serial | None = None
        self._stop = threading.Event()
        self.app_watchdog_s = app_watchdog_s
        self._app_alive = time.monotonic()
        self._threads = [threading.Thread(target=self._run, name="serial-read", daemon=True),
                         threading.Thread(target=self._beat, name="serial-heartbeat", daemon=True)]

    # -- lifecycle --
    def start(self) -> SerialLink:
        for t in self._threads:
            t.start()
        return self

    def wait_connected(self, timeout: float) -> bool:
        """True once the port is open and the robot sent its features."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.state().features is not None and self.state().connected:
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.drive(0, 0)
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=2)
        self._drop_port()

    # -- what the app uses --
    def state(self) -> RobotState:
        """A copy of what the robot last reported."""
        with self._lock:
            s = self._state
            return RobotState(s.connected, s.features, s.rpm, s.ticks, s.ticks_ns, s.sonar_cm, s.volts,
                              s.low_battery, list(s.bumps), list(s.events), s.reboots, s.reconnects)

    def take_bumps(self) -> list[Bump]:
        with self._lock:
            bumps, self._state.bumps = self._state.bumps, []
            return bumps

    def take_events(self) -> list[SafetyEvent]:
        with self._lock:
            events, self._state.events = self._state.events, []
            return events

    def drive(self, left: int, right: int) -> None:
        """Duty -255..255 per side. The app loop calls it every step: that also keeps the heartbeat going."""
        self._app_alive = time.monotonic()
        self._write(motor(left, right))

    def send(self, line: str) -> None:
        self._write(line)

    # -- plumbing --
    def _write(self, line: str) -> bool:
        port = self._port
        if port is None:
            return False
        try:
            port.write(line.encode("ascii"))
            return True
        except (serial.SerialException, OSError) as e:
            log.warning("write to %s failed (%s); reconnecting", self.port_name, e)
            self._drop_port()
            return False

    def _drop_port(self) -> None:
        with self._lock:
            port, self._port = self._port, None
            self._state.connected = False
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def _configure(self) -> None:
        s = self.settings
        for line in (heartbeat(), brake_mode(s.brake), interval("w", s.wheel_ms), interval("s", s.sonar_ms),
                     interval("v", s.voltage_ms), interval("b", s.bumper_ms), motor(0, 0), features()):
            self._write(line)

    def _connect(self) -> None:
        backoff, tries = 0.1, 0
        while not self._stop.is_set():
            try:
                port = self._open_port(self.port_name)
            except (serial.SerialException, OSError) as e:
                tries += 1
                # said plainly once (a wrong --port, or the cable out), then quietly while it retries
                level = logging.WARNING if tries in (1, 30) else logging.DEBUG
                log.log(level, "robot port %s not available (%s); is the robot plugged in, and is that its port? "
                        "retrying every %.1f s", self.port_name, e, min(2.0, backoff * 2))
                self._stop.wait(backoff)
                backoff = min(2.0, backoff * 2)
                continue
            with self._lock:
                self._port = port
                self._state.connected = True
                self._state.features = None
                self._state.reconnects += 1
            self._configure()
            return

    def _run(self) -> None:
        buf = b""
        while not self._stop.is_set():
            if self._port is None:
                self._connect()
                buf = b""
                continue
            try:
                chunk = self._port.read(256)
            except (serial.SerialException, OSError, TypeError, AttributeError) as e:
                log.warning("robot port %s lost (%s); reconnecting", self.port_name, e)
                self._drop_port()
                continue
            if not chunk:
                continue
            buf += chunk
            *lines, buf = buf.split(b"\n")
            if len(buf) > 256:  # no newline in a long run: noise, not a line
                buf = b""
            for raw in lines:
                reading = parse_line(raw.decode("ascii", "replace"))
                if reading is not None:
                    self._apply(reading)

    def _apply(self, r: Reading) -> None:
        with self._lock:
            s = self._state
            if isinstance(r, Ready):
                s.reboots += 1
                s.features = None
            elif isinstance(r, Features):
                s.features = r
            elif isinstance(r, Voltage):
                s.volts = r.volts
            elif isinstance(r, WheelRpm):
                s.rpm = r
            elif isinstance(r, Ticks):
                s.ticks, s.ticks_ns = r, time.monotonic_ns()
            elif isinstance(r, Sonar):
                s.sonar_cm = r.cm
            elif isinstance(r, Bump):
                s.bumps.append(r)
            elif isinstance(r, LowBattery):
                s.low_battery = r.low
            elif isinstance(r, SafetyEvent):
                s.events.append(r)
        if isinstance(r, Ready):
            self._configure()  # a reboot forgot the heartbeat, the intervals and the brake mode
        if self.on_reading is not None:
            self.on_reading(r)

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_PERIOD_S):
            if self._port is not None and time.monotonic() - self._app_alive < self.app_watchdog_s:
                self._write(heartbeat())
