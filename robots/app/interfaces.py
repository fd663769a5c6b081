"""What the app needs from a robot, whichever it is: a body, a visual tracker, a camera, an operator.

The real robot implements them over its serial line, OpenCV and a VIO socket (robots/real); a
simulated robot over ProceduralSim. The app (robots/app/runner.py) sees only these.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from robots.app.episode import OperatorInput


@dataclass(frozen=True)
class BodyReading:
    """The body's sensors at one step."""

    connected: bool  # the robot answers (serial link up and features known)
    wheel_speeds: tuple[float, float] | None = None  # m/s per side over the last step
    rpm: tuple[float, float] | None = None
    ticks: tuple[int, int] | None = None
    sonar_cm: float | None = None
    bump: str | None = None  # the code of a bump since the last reading
    volts: float | None = None
    low_battery: bool = False
    gyro: tuple[float, float, float] | None = None  # rad/s, z up (the phone's or the robot's IMU)
    accel: tuple[float, float, float] | None = None


class Body(Protocol):
    def read(self) -> BodyReading: ...

    def drive(self, left: float, right: float) -> None:
        """Wheel commands in [-1, 1]; called every step (also with zeros), which keeps safety watchdogs fed."""


@dataclass(frozen=True)
class PoseSample:
    """One pose of the visual tracker (ARCore or another VIO), in its own floor frame."""

    t_ns: int
    x: float
    y: float
    yaw: float
    z: float = 0.0  # height: a jump means the robot was picked up
    tracking: bool = True  # the tracker's own state; False: it knows it is lost
    gyro_z: float | None = None  # the phone's yaw rate, when the tracker sends it along


class PoseSource(Protocol):
    def latest(self) -> PoseSample | None:
        """The newest sample, or None when there was none since the last call."""

    def close(self) -> None: ...


class Camera(Protocol):
    def grab(self, now_ns: int) -> bytes | None:
        """A JPEG frame when one is due (at most `max_fps`), else None."""

    def close(self) -> None: ...


class Operator(Protocol):
    def read(self, now_ns: int) -> OperatorInput: ...
