"""The OpenBot body over its serial link, as the app's `Body`."""

from __future__ import annotations

import logging
import time

from contracts.policy.geometry import OPENBOT, Body, tick_delta
from robots.app.interfaces import BodyReading
from robots.real.serial_link import SerialLink

log = logging.getLogger(__name__)

#: s without a tick report (the link asks for 20 Hz) after which the log says so: without wheel speeds
#: the pose is dead-reckoned blind, and wheel-only tracking is lost within about 2 s
ODOMETRY_SILENCE_S = 0.5


class SerialBody:
    def __init__(self, link: SerialLink, body: Body = OPENBOT):
        self.link = link
        self.body = body
        self._ticks: tuple[int, int, int] | None = None  # left, right, arrival ns of the last tick report used
        self._reboots = 0
        self._connected = False
        self._heard_ns = 0  # monotonic ns of the last tick report, or of the connect if later
        self._silent = False

    def read(self) -> BodyReading:
        st = self.link.state()
        bumps = self.link.take_bumps()
        speeds = None
        if st.ticks is not None:
            now = (st.ticks.left, st.ticks.right, st.ticks_ns)
            before = self._ticks
            if before is not None and now[2] > before[2] and st.reboots == self._reboots:
                dt = (now[2] - before[2]) / 1e9
                m = self.body.metres_per_tick
                speeds = (tick_delta(now[0], before[0]) * m / dt, tick_delta(now[1], before[1]) * m / dt)
            if before is None or now[2] != before[2]:
                self._ticks = now
        self._reboots = st.reboots  # the counts restart at a reboot: no speed across one
        self._watch_odometry(st.connected, st.ticks_ns)
        return BodyReading(
            connected=st.connected and st.features is not None,
            wheel_speeds=speeds,
            rpm=(st.rpm.left, st.rpm.right) if st.rpm else None,
            ticks=(st.ticks.left, st.ticks.right) if st.ticks else None,
            sonar_cm=st.sonar_cm,
            bump=bumps[-1].code if bumps else None,
            volts=st.volts,
            low_battery=st.low_battery,
        )

    def _watch_odometry(self, connected: bool, ticks_ns: int) -> None:
        now = time.monotonic_ns()
        if connected and not self._connected:
            self._heard_ns = now  # silence counts from the (re)connect, not from before the cable went
        self._connected = connected
        self._heard_ns = max(self._heard_ns, ticks_ns)
        silent = connected and (now - self._heard_ns) / 1e9 > ODOMETRY_SILENCE_S
        if silent and not self._silent:
            log.warning("no wheel odometry from the robot for %.1f s: the pose is dead-reckoned blind",
                        (now - self._heard_ns) / 1e9)
        elif self._silent and not silent and connected:
            log.info("wheel odometry back")
        self._silent = silent

    def drive(self, left: float, right: float) -> None:
        self.link.drive(self.body.duty(left), self.body.duty(right))
