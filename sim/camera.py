"""The phone camera's intrinsics (pinhole, OpenCV convention: pixel (0, 0) is the top-left
pixel, its centre at (0.5, 0.5); x right, y down)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int = 160
    height: int = 90
    # openbot.xml's fovy (50 deg) at 160 x 90, rounded (from_fovy(50) gives 96.503): about 79 deg
    # horizontal. A literal, because from_fovy's value would move every ray and rendered pixel a
    # little; tests/sim/test_robot_model.py checks that it stays within rounding of the MJCF's fovy.
    fx: float = 96.5
    fy: float = 96.5
    cx: float = 80.0
    cy: float = 45.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"camera intrinsics must be positive: {self}")

    @staticmethod
    def from_fovy(fovy_deg: float, width: int = 160, height: int = 90) -> CameraIntrinsics:
        f = (height / 2) / math.tan(math.radians(fovy_deg) / 2)
        return CameraIntrinsics(width, height, f, f, width / 2, height / 2)

    def spaced_columns(self, n: int) -> np.ndarray:
        """`n` evenly spaced pixel columns, the first and the last included: the floor boundary's."""
        return np.round(np.linspace(0, self.width - 1, n)).astype(np.intp)

    def column_slopes(self) -> np.ndarray:
        """For each pixel column, x / z of the rays through its centre (positive = right)."""
        return (np.arange(self.width) + 0.5 - self.cx) / self.fx

    def row_slopes(self) -> np.ndarray:
        """For each pixel row, y / z of the rays through its centre (positive = down)."""
        return (np.arange(self.height) + 0.5 - self.cy) / self.fy

    def mujoco_principal(self) -> tuple[float, float]:
        """MuJoCo's principal point is an offset from the image centre, positive left and up
        (measured against renders in tests/sim/test_sensors.py)."""
        return self.width / 2 - self.cx, self.height / 2 - self.cy
