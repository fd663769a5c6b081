"""The OpenBot body in numbers: the one place host code reads them.

Sources:
- sim/robot/openbot/openbot.xml, read through `sim.robot.openbot.BODY`: the wheel radius and the
  track (the wheel bodies' y), so the MJCF is their one source.
- Copied from the firmware (keep in step): firmware/src/core/config.h and firmware/README.md: 20 ticks
  per revolution per sensor, two sensors per side summed in the `t` report, so 40 ticks make one
  wheel revolution; firmware/emu/obemu.c: 300 rpm at full duty (the emulator's default `--max-rpm`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.robot.openbot import BODY

TICK_WRAP = 1 << 32  # the firmware's tick counters are 32-bit and wrap


@dataclass(frozen=True)
class Body:
    wheel_radius_m: float = BODY.wheel_radius
    track_m: float = BODY.track  # distance between the left and right wheels
    ticks_per_rev: int = 40  # per side, as the `t` report counts them
    max_rpm: float = 300.0  # wheel rpm at full duty (255)
    max_duty: int = 255

    @property
    def metres_per_tick(self) -> float:
        return 2 * math.pi * self.wheel_radius_m / self.ticks_per_rev

    @property
    def max_speed_mps(self) -> float:
        return self.rpm_to_mps(self.max_rpm)

    def rpm_to_mps(self, rpm: float) -> float:
        return rpm / 60.0 * 2 * math.pi * self.wheel_radius_m

    def wheels_to_twist(self, v_left: float, v_right: float) -> tuple[float, float]:
        """Wheel surface speeds (m/s) to the unicycle's (v, omega)."""
        return (v_left + v_right) / 2, (v_right - v_left) / self.track_m

    def duty(self, command: float) -> int:
        """A normalized wheel command in [-1, 1] to the firmware's duty -255..255."""
        return round(max(-1.0, min(1.0, command)) * self.max_duty)


def tick_delta(now: int, before: int) -> int:
    """Signed tick difference across the firmware's 32-bit wrap."""
    d = (now - before) % TICK_WRAP
    return d - TICK_WRAP if d >= TICK_WRAP // 2 else d


OPENBOT = Body()
