"""The OpenBot body over its serial link, as the app's `Body`."""

from __future__ import annotations

from robots.app.interfaces import BodyReading
from robots.geometry import OPENBOT, Body, tick_delta
from robots.real.serial_link import SerialLink


class SerialBody:
    def __init__(self, link: SerialLink, body: Body = OPENBOT):
        self.link = link
        self.body = body
        self._ticks: tuple[int, int, int] | None = None  # left, right, arrival ns of the last tick report used
        self._reboots = 0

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

    def drive(self, left: float, right: float) -> None:
        self.link.drive(self.body.duty(left), self.body.duty(right))
