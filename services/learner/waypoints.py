"""Waypoints from the robot's own map: the policy's goal features toward a point on the way round
what the robot has seen, instead of straight at the goal.

The shipped policy succeeds nearly always where the goal is in straight reach and half the time
where the way is a detour (docs/learner.md); driven toward waypoints on the true shortest path it
succeeds in every eval world. This is the honest version: the map is what the robot itself saw.

- map: an occupancy grid (`cell_m`) around the start; each frame marks the floor-boundary hits
  within `range_m` (a column's uppermost floor row is where the floor ends, at distance
  h fy / (row + 0.5 - cy) ahead of the level camera) at the tracked pose;
- plan: a wavefront from the goal over the hits inflated by `inflate_m`, unknown cells free,
  every `replan_every` frames;
- waypoint: while the map sees anything on the straight line to the goal, the farthest point in
  sight within `look_m` along the path down the wavefront; else the goal itself.

Uses only what a robot has: its tracked pose, the goal, and the boundary the policy sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from sim.camera import CameraIntrinsics
from sim.envspec import descend, wavefront

CAMERA_HEIGHT_M = 0.1  # the phone camera above the floor (sim/robot/openbot/openbot.xml)
CAMERA_AHEAD_M = 0.105  # and ahead of the axle midpoint


@dataclass(frozen=True)
class WaypointConfig:
    look_m: float = 3.0  # how far along the path a waypoint may be
    range_m: float = 3.0  # boundary hits farther than this are not mapped (rows are coarse there)
    cell_m: float = 0.1
    size_m: float = 24.0  # the map's side, centred on the start
    inflate_m: float = 0.2  # about the robot's turning radius
    replan_every: int = 1  # frames (every 5 scored 0.803 on the selection worlds, every one 0.837)


class Waypoints:
    """One episode's map and plan. `goal_features(pose, boundary)` each frame gives the (distance,
    angle) the policy should see."""

    def __init__(self, start_xy: tuple[float, float], goal_xy: tuple[float, float], columns: np.ndarray,
                 intrinsics: CameraIntrinsics | None = None, config: WaypointConfig | None = None) -> None:
        self.cfg = cfg = config or WaypointConfig()
        self.cam = intrinsics or CameraIntrinsics()
        self.goal = np.asarray(goal_xy, np.float64)
        self.n = round(cfg.size_m / cfg.cell_m)
        self.x0, self.y0 = start_xy[0] - cfg.size_m / 2, start_xy[1] - cfg.size_m / 2
        self.hits = np.zeros((self.n, self.n), bool)
        self.slopes = (np.asarray(columns) + 0.5 - self.cam.cx) / self.cam.fx  # right per metre ahead
        self._blocked = self.hits
        self._dist: np.ndarray | None = None
        self._since_plan = 0

    def cell(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.clip(((y - self.y0) / self.cfg.cell_m).astype(int), 0, self.n - 1)
        j = np.clip(((x - self.x0) / self.cfg.cell_m).astype(int), 0, self.n - 1)
        return i, j

    def observe(self, pose: tuple[float, float, float], boundary: np.ndarray) -> None:
        """Mark the floor-boundary hits of one frame (row / image height per column, 1 = no floor)."""
        x, y, yaw = pose
        down = (np.asarray(boundary) * self.cam.height + 0.5 - self.cam.cy) / self.cam.fy
        ahead = np.where(down > 1e-6, CAMERA_HEIGHT_M / np.maximum(down, 1e-6), np.inf)
        hit = ahead <= self.cfg.range_m
        if not hit.any():
            return
        fwd, left = CAMERA_AHEAD_M + ahead[hit], -ahead[hit] * self.slopes[hit]
        c, s = math.cos(yaw), math.sin(yaw)
        i, j = self.cell(x + c * fwd - s * left, y + s * fwd + c * left)
        self.hits[i, j] = True

    def _plan(self) -> None:
        r = max(1, round(self.cfg.inflate_m / self.cfg.cell_m))
        blocked = cv2.dilate(self.hits.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool)
        (gi,), (gj,) = self.cell(self.goal[:1], self.goal[1:])
        blocked[gi, gj] = False
        self._blocked, self._dist = blocked, wavefront(~blocked, (int(gi), int(gj)))

    def _in_sight(self, p: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Whether each straight segment p -> point misses the inflated hits (the robot's own
        surroundings, 0.25 m, excepted: it may stand within the inflation of a wall it passes)."""
        longest = float(np.linalg.norm(points - p, axis=1).max())
        t = np.linspace(0.0, 1.0, 2 + math.ceil(2 * longest / self.cfg.cell_m))  # half-cell steps
        seg = p + (points[:, None, :] - p) * t[None, :, None]
        near = np.linalg.norm(seg - p, axis=2) < 0.25
        i, j = self.cell(seg[..., 0], seg[..., 1])
        return (~self._blocked[i, j] | near).all(axis=1)

    def _path(self, i: int, j: int) -> np.ndarray:
        """Cell centres from (i, j) down the wavefront to the goal, the goal itself last."""
        assert self._dist is not None
        a = np.asarray(descend(self._dist, (i, j)), np.float64)
        pts = np.stack((self.x0 + (a[:, 1] + 0.5) * self.cfg.cell_m, self.y0 + (a[:, 0] + 0.5) * self.cfg.cell_m), 1)
        pts[-1] = self.goal
        return pts

    def waypoint(self, pose: tuple[float, float, float]) -> np.ndarray:
        """Where the policy should drive now (the goal itself where the map has nothing better)."""
        if self._dist is None or self._since_plan >= self.cfg.replan_every:
            self._plan()
            self._since_plan = 0
        self._since_plan += 1
        p = np.asarray(pose[:2], np.float64)
        if self._in_sight(p, self.goal[None])[0]:
            return self.goal
        d = self._dist
        assert d is not None
        (pi,), (pj,) = self.cell(p[:1], p[1:])
        if d[pi, pj] < 0:  # standing in an inflated hit: start from the nearest cell with a way
            w = 4
            i0, j0 = max(pi - w, 0), max(pj - w, 0)
            ii, jj = np.nonzero(d[i0 : pi + w + 1, j0 : pj + w + 1] >= 0)
            if ii.size == 0:
                return self.goal  # the map knows no way: the goal, as without one
            k = int(np.argmin((ii + i0 - pi) ** 2 + (jj + j0 - pj) ** 2))
            pi, pj = int(ii[k] + i0), int(jj[k] + j0)
        pts = self._path(pi, pj)
        along = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
        near = np.nonzero(along <= self.cfg.look_m)[0]
        seen = near[self._in_sight(p, pts[near])]
        return pts[seen[-1]] if seen.size else pts[min(1, len(pts) - 1)]

    def goal_features(self, pose: tuple[float, float, float], boundary: np.ndarray) -> np.ndarray:
        """This frame's (distance, angle + = left) toward the waypoint, after mapping its boundary."""
        self.observe(pose, boundary)
        w = self.waypoint(pose)
        dx, dy = w[0] - pose[0], w[1] - pose[1]
        return np.array([math.hypot(dx, dy), math.remainder(math.atan2(dy, dx) - pose[2], math.tau)], np.float32)
