"""Ray-cast observations: the floor boundary, depth rays, and the robot's telemetry.

Floor boundary, exactly and without rendering: for each image column, the uppermost pixel row
whose ray meets the floor. The camera is level (the base cannot pitch or roll) and every solid is
a vertical prism standing on the floor, so each column's rays lie in one vertical plane and the
question is one of intervals along the column's horizontal line; sim/prism_rays.py answers it
for all columns and depth rays in one compiled call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim import prism_rays
from sim.camera import CameraIntrinsics
from sim.world import WORLD_GROUPS, World


@dataclass
class RayCaster:
    """Casts the per-step ray observations for one camera; buffers are reused across steps.

    `columns` are the image columns whose floor boundary goes into the observation; the depth
    rays fan out evenly in angle across the image's horizontal field of view.
    """

    cam: CameraIntrinsics
    columns: np.ndarray
    n_depth: int = 11
    depth_range: float = 5.0

    def __post_init__(self) -> None:
        cam = self.cam
        self.columns = np.asarray(self.columns, dtype=np.intp)
        if self.columns.size == 0 or self.columns.min() < 0 or self.columns.max() >= cam.width:
            raise ValueError(f"boundary columns must lie in [0, {cam.width}); got {self.columns}")
        edge = (np.array([0.0, cam.width]) - cam.cx) / cam.fx
        angles = np.linspace(math.atan(edge[0]), math.atan(edge[1]), self.n_depth)
        slopes = np.concatenate([cam.column_slopes()[self.columns], np.tan(angles)])
        # Depth rays: forward depth to distance along the ray, and to [0, 1].
        self._rays = prism_rays.ray_table(slopes, np.sqrt(1 + np.tan(angles) ** 2) / self.depth_range)
        self._horizon = cam.cy - 0.5  # row v's ray sinks (v - horizon) / fy per metre ahead
        self.boundary = np.empty(self.columns.size, dtype=np.float32)  # rows, float
        self.depth = np.empty(self.n_depth, dtype=np.float32)  # in [0, 1]
        self._world: World | None = None

    def _bind(self, world: World) -> None:
        """Read the world's solids and cache the views into its data (valid as long as the world)."""
        self._world = world
        self._solids = prism_rays.prisms(world.model, world.data, WORLD_GROUPS)
        self._scratch = np.empty((8, len(self._solids)))
        self._pos = world.data.cam_xpos[world.camera]
        self._xmat = world.data.cam_xmat[world.camera]

    def cast(self, world: World) -> None:
        """Fill `boundary` (rows of `columns`) and `depth` (normalised distances)."""
        if world is not self._world:
            self._bind(world)
        prism_rays.cast(
            self._solids, self._pos, self._xmat, self._rays, self._horizon, self.cam.fy, self.cam.height,
            self._scratch, self.boundary, self.depth,
        )  # fmt: skip


def floor_boundary(world: World) -> np.ndarray:
    """The uppermost floor pixel row of every image column (int; height = no floor visible)."""
    caster = RayCaster(world.intrinsics, np.arange(world.intrinsics.width), n_depth=1)
    caster.cast(world)
    return caster.boundary.astype(np.int32)


@dataclass(frozen=True)
class Telemetry:
    """What the robot itself measures, plus its ground truth pose (sim only).

    Units: m, rad, s; wheel ticks with `ticks_per_rev` per wheel revolution.
    """

    time: float
    pose: tuple[float, float, float]  # ground truth x, y, yaw in the world
    pose_estimate: tuple[float, float, float]  # what the phone's tracking reports
    tracking: bool  # False during a tracking-loss period
    odometry: tuple[float, float, float]  # dead reckoning from the encoders, from the start
    wheel_ticks: tuple[int, int]
    wheel_speed: tuple[float, float]  # rad/s
    sonar: float  # m; the cutoff (3 m) when there is no echo
    bump_front: bool
    bump_back: bool
    gyro: tuple[float, float, float]
    accelerometer: tuple[float, float, float]
    collision: bool
