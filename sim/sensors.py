"""Ray-cast observations: the floor boundary, depth rays, and the robot's telemetry.

Floor boundary, exactly and without rendering. The camera is level (the base cannot pitch or
roll) and every solid is a vertical prism standing on the floor, so each image column's rays lie
in one vertical plane and share one horizontal direction. The ray of column u and row v (slopes
s = (u + .5 - cx) / fx, t = (v + .5 - cy) / fy, t > 0 below the horizon) meets the floor at
forward depth h / t, h the camera height. If the column's horizontal ray at camera height first
meets a solid at forward depth z, every prism at least as tall as the camera blocks the floor
beyond z, so the uppermost floor row is the smallest v with h / t < z:

    v = floor(cy - 0.5 + fy * h / z) + 1        (z = inf: the first row below the horizon)

One ray per column. Obstacles lower than the camera are the exception (rays pass over them and
may see floor behind): a second horizontal ray per column, at floor level and testing only those
obstacles, finds the columns where one stands in front; there the rows in between are cast one
pixel ray each (the first row alone first: behind a low obstacle it mostly sees floor already)
and the first that hits the floor wins. All rays start at the camera centre (or right below it),
so each pass is a single batched `mj_multiRay`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.camera import CameraIntrinsics
from sim.world import LOW_GROUPS, WORLD_GROUPS, World

#: No hit within the scene (mj_multiRay returns -1).
NO_HIT = -1.0
_FAR = 1e6


def boundary_rows(depth: np.ndarray, height_m: float, cam: CameraIntrinsics) -> np.ndarray:
    """Uppermost floor row per column from the forward depth (m) of its first tall solid."""
    z = np.where(depth > 0, depth, np.inf)
    rows = np.floor(cam.cy - 0.5 + cam.fy * height_m / z) + 1
    return np.clip(rows, 0, cam.height)


@dataclass
class RayCaster:
    """Casts the per-step ray observations for one camera; buffers are reused across steps.

    `columns` are the image columns whose floor boundary goes into the observation; the depth
    rays fan out evenly in angle across the image's horizontal field of view.

    This runs at every control step, beside ~40 us of physics, so it is written for few numpy
    calls on preallocated buffers: one matmul turns all directions into the world frame, one
    `mj_multiRay` casts the boundary and depth rays together (a call costs ~5 us of set-up on a
    typical world, each ray ~0.2 us), and the conversions to rows and distances are a handful of
    in-place ufuncs with no masks (see `cast`).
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
        n, k = slopes.size, self.columns.size
        # Rays are (s, 0, -1) in the camera frame, not normalised: mj_multiRay then returns the
        # forward depth itself; the Euclidean length is depth * sqrt(1 + s^2).
        self._cam_dirs = np.stack([slopes, np.zeros(n), -np.ones(n)], axis=1)
        self._depth_norm = np.sqrt(1 + np.tan(angles) ** 2) / self.depth_range
        # Row r (1..H) is floor when c + fy h / z >= r - 1 (c = cy - 0.5, see boundary_rows),
        # that is when z / h <= fy / (r - 1 - c) (always when r - 1 - c <= 0); so the boundary
        # row is H minus the number of these limits below z / h: one searchsorted per step.
        need = np.arange(cam.height) - (cam.cy - 0.5)
        with np.errstate(divide="ignore"):
            self._limits = np.sort(np.where(need > 0, cam.fy / need, np.inf))
        self._row_of = np.arange(cam.height, -1, -1, dtype=np.float32)  # H - (limits below)
        self._vec = np.empty((n, 3))
        self._vec_flat = self._vec.reshape(-1)
        self._geom = np.empty(n, dtype=np.int32)
        self._dist = np.empty(n)
        self._far = np.empty(n)
        self._k = k
        self._far_cols, self._far_depth = self._far[:k], self._far[k:]
        self._scaled = np.empty(k)
        self._depth_tmp = np.empty(self.n_depth)
        # Floor-level pass for obstacles lower than the camera (only in worlds that have them).
        self._foot = np.empty(3)
        self._low_geom = np.empty(k, dtype=np.int32)
        self._low = np.empty(k)
        self.boundary = np.empty(k, dtype=np.float32)  # rows, float
        self.depth = np.empty(self.n_depth, dtype=np.float32)  # in [0, 1]
        self._world: World | None = None

    def _bind(self, world: World) -> None:
        """Cache the views into this world's data (they stay valid as long as the world)."""
        d = world.data
        self._world = world
        self._m, self._d = world.model, d
        self._rot = d.cam_xmat[world.camera].reshape(3, 3)
        self._pnt = d.cam_xpos[world.camera]

    def cast(self, world: World) -> None:
        """Fill `boundary` (rows of `columns`) and `depth` (normalised distances)."""
        if world is not self._world:
            self._bind(world)
        np.matmul(self._cam_dirs, self._rot.T, out=self._vec)
        dist, pnt = self._dist, self._pnt
        mujoco.mj_multiRay(
            self._m, self._d, pnt, self._vec_flat, WORLD_GROUPS, 1, -1,
            self._geom, dist, None, dist.size, _FAR,
        )  # fmt: skip
        # A miss is -1; mod _FAR makes it _FAR - 1, farther than anything, and keeps every hit
        # (0 < z < _FAR) as it is: no mask, no branch.
        np.mod(dist, _FAR, out=self._far)
        np.multiply(self._far_cols, 1.0 / float(pnt[2]), out=self._scaled)
        self._row_of.take(np.searchsorted(self._limits, self._scaled), out=self.boundary)
        if world.has_low_obstacles:
            _low_obstacles(self, world)
        np.multiply(self._far_depth, self._depth_norm, out=self._depth_tmp)
        np.minimum(self._depth_tmp, 1.0, out=self.depth)

    def _cast_rows(self, columns: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Geom hit first by the ray through the centre of pixel (row, column) of each pair."""
        t = (rows + 0.5 - self.cam.cy) / self.cam.fy
        rot = self._rot
        dirs = np.outer(self._cam_dirs[columns, 0], rot[:, 0]) - np.outer(t, rot[:, 1]) - rot[:, 2]
        n = rows.size
        geom, dist = np.empty(n, dtype=np.int32), np.empty(n)
        mujoco.mj_multiRay(
            self._m, self._d, self._pnt, dirs.reshape(-1), WORLD_GROUPS, 1, -1, geom, dist, None, n, _FAR
        )
        return geom


def _low_obstacles(caster: RayCaster, world: World) -> None:
    """Correct `caster.boundary` where an obstacle lower than the camera stands in front of the
    first tall solid. A ray at floor level finds those columns (~4 us: it tests only the low
    geoms); in most steps there are none."""
    k, cam = caster._k, caster.cam
    foot, low, pnt = caster._foot, caster._low, caster._pnt
    foot[0], foot[1], foot[2] = pnt[0], pnt[1], 0.002
    mujoco.mj_multiRay(
        caster._m, caster._d, foot, caster._vec_flat[: 3 * k], LOW_GROUPS, 1, -1,
        caster._low_geom, low, None, k, _FAR,
    )  # fmt: skip
    np.mod(low, _FAR, out=low)  # misses farther than anything, as in cast
    hit = low < caster._far_cols
    if not np.count_nonzero(hit):
        return
    # The rows from the tall solid's boundary down to the low obstacle's front face may see
    # floor past the low obstacle: the boundary is the first of them whose pixel ray meets the
    # floor, else the low obstacle's own boundary. Behind a low obstacle the first row mostly
    # sees floor already, so it is cast alone first; only columns where it does not get the
    # rest of their rows cast.
    h = float(pnt[2])
    columns = np.nonzero(hit)[0]
    top = caster.boundary[columns].astype(np.intp)
    bottom = boundary_rows(low[columns], h, cam).astype(np.intp)
    out = bottom.astype(np.float32)
    todo = np.nonzero(top < bottom)[0]  # (indices into `columns`) the others have no rows between
    if todo.size == 0:
        caster.boundary[columns] = out
        return
    seen = caster._cast_rows(columns[todo], top[todo]) == world.floor_geom
    out[todo[seen]] = top[todo[seen]]
    rest = todo[~seen]
    n = bottom[rest] - top[rest] - 1
    if n.sum() > 0:
        which = np.repeat(rest, n)
        starts = np.cumsum(n) - n
        rows = top[which] + 1 + np.arange(n.sum()) - np.repeat(starts, n)
        floor = caster._cast_rows(columns[which], rows) == world.floor_geom
        # Rows come in increasing order per column and are all above `bottom`: the minimum of
        # the floor rows per column is the first that sees floor.
        np.minimum.at(out, which[floor], rows[floor].astype(np.float32))
    caster.boundary[columns] = out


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
