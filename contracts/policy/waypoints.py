"""Waypoints from the robot's own map: the policy's goal features toward a point on the way round
what the robot has seen, instead of straight at the goal.

The shipped policy succeeds nearly always where the goal is in straight reach and half the time
where the way is a detour (docs/learner.md); driven toward waypoints on the true shortest path it
succeeds in every eval world. This is the honest version: the map is what the robot itself saw.

- map: evidence per cell (`cell_m`) around the start, from each frame's floor boundary at the
  tracked pose, within `range_m`: + where a column's floor ends (between its uppermost floor row's
  floor point and the row above's, `hit_row`: a span of 0.1 m at 1 m, 0.4 m at 2 m), - on the floor
  it saw up to there, so that a hit a coarse far row put in the way goes once the floor is seen;
- plan: a wavefront from the goal over the hits inflated by the first of `inflate_m` that leaves
  the robot a way (a door the wide one closes is taken with the narrow one), unknown cells free,
  anew whenever that could change the way;
- waypoint: while the map sees anything on the straight line to the goal, the farthest point in
  sight within `look_m` along the path down the wavefront; else the goal itself;
- unstick: a robot that holds still off its way (the policy may, facing an obstacle) turns on the
  spot toward the waypoint.

Uses only what a robot has: its tracked pose, the goal, and the boundary the policy sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from contracts.policy.observations import ObsSpec
from sim.camera import CameraIntrinsics
from sim.envspec import descend, wavefront
from sim.robot.openbot import BODY
from sim.unicycle import heading_to

CAMERA_HEIGHT_M = BODY.camera_height  # the phone camera above the floor, m
CAMERA_AHEAD_M = BODY.camera_ahead  # and ahead of the axle midpoint, m


@dataclass(frozen=True)
class WaypointConfig:
    look_m: float = 3.0  # how far along the path a waypoint may be
    range_m: float = 3.0  # boundary hits farther than this are not mapped (rows are coarse there)
    cell_m: float = 0.1
    size_m: float = 24.0  # the map's side, centred on the start
    inflate_m: tuple[float, ...] = (0.2, 0.1)  # about the robot's radius; tried in turn until the map has a way
    hit_row: float = 0.0  # where between the two rows the floor is taken to end: 0.5 the near one, -0.5 the far
    hit_weight: int = 2  # a hit outweighs this many sightings of floor in its cell
    evidence_max: int = 4
    # unstick: a robot that has not moved (`stuck_m`, `stuck_rad`) for `stuck_frames` while its
    # waypoint is off to one side turns on the spot toward it (at most `turn_frames`): the policy
    # may hold still facing an obstacle, trading the goal for safety, and a turn in place is safe
    # wherever the robot fits (its footprint is a disc of sim.envspec.ROBOT_RADIUS)
    unstick: bool = True
    stuck_frames: int = 20
    stuck_m: float = 0.05
    stuck_rad: float = 0.2
    turn_frames: int = 40
    turn_speed: float = 0.6
    facing_rad: float = 0.2  # turned far enough


def config_for(spec: ObsSpec, waypoints: bool | None = None) -> WaypointConfig | None:
    """The waypoints that a policy of `spec` drives toward: as it was trained unless `waypoints`
    says otherwise (ObsSpec.guided); None where it drives straight at the goal."""
    return WaypointConfig() if spec.guided(waypoints) else None


@numba.njit(cache=True, nogil=True)
def _segments_clear(blocked: np.ndarray, p: np.ndarray, d: np.ndarray, samples: int, x0: float, y0: float,
                    cell_m: float, near_m2: float) -> np.ndarray:
    """Whether each segment p -> p + d[k], at `samples` evenly spaced points (np.linspace's), meets no
    blocked cell farther than sqrt(near_m2) from p (compiled: the guide asks it several times a frame)."""
    n = blocked.shape[0]
    step = 1.0 / (samples - 1)
    out = np.ones(len(d), np.bool_)
    for k in range(len(d)):
        for s in range(samples):
            t = s * step if s < samples - 1 else 1.0
            ox, oy = d[k, 0] * t, d[k, 1] * t
            if ox * ox + oy * oy < near_m2:
                continue
            i = min(max(int((p[1] + oy - y0) / cell_m), 0), n - 1)
            j = min(max(int((p[0] + ox - x0) / cell_m), 0), n - 1)
            if blocked[i, j]:
                out[k] = False
                break
    return out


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
        # evidence per cell: + where the floor ended, - where floor was seen; a hit where it is > 0
        self.evidence = np.zeros((self.n, self.n), np.int8)
        self.slopes = (np.asarray(columns) + 0.5 - self.cam.cx) / self.cam.fx  # right per metre ahead
        self._blocked = self.hits
        self._dist: np.ndarray | None = None  # the wavefront's steps; None while the goal is in sight
        self._planned = self.hits
        self._level = 0  # the inflation (of inflate_m) that the plan is of
        self._discs = [cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
                       for r in (max(1, round(m / cfg.cell_m)) for m in cfg.inflate_m)]
        self._poses: list[tuple[float, float, float]] = []
        self._angle = 0.0
        self._turn_left = 0  # frames the turn may still take; then as many frames before another
        self._rest = 0

    def cell_of(self, xy: np.ndarray) -> tuple[int, int]:
        """The cell of one point: `cell` without arrays (the planner asks it a few times a frame)."""
        return (min(max(int((xy[1] - self.y0) / self.cfg.cell_m), 0), self.n - 1),
                min(max(int((xy[0] - self.x0) / self.cfg.cell_m), 0), self.n - 1))

    def cell(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # minimum(maximum()): np.clip's checks cost more than the clipping at these sizes
        i = np.minimum(np.maximum(((y - self.y0) / self.cfg.cell_m).astype(int), 0), self.n - 1)
        j = np.minimum(np.maximum(((x - self.x0) / self.cfg.cell_m).astype(int), 0), self.n - 1)
        return i, j

    @property
    def hits(self) -> np.ndarray:
        return self.evidence > 0

    def _ahead(self, rows: np.ndarray, offset: float) -> np.ndarray:
        """How far ahead of the camera the ray of `rows` + `offset` meets the floor (inf: above the horizon)."""
        down = (rows + offset - self.cam.cy) / self.cam.fy
        return np.where(down > 1e-6, CAMERA_HEIGHT_M / np.maximum(down, 1e-6), np.inf)

    def observe(self, pose: tuple[float, float, float], boundary: np.ndarray) -> None:
        """Map one frame's floor boundary (row / image height per column, 1 = no floor): a hit where
        the floor ends, free cells where it was seen."""
        cfg = self.cfg
        x, y, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)

        def cells(ahead: np.ndarray, slopes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            fwd, left = CAMERA_AHEAD_M + ahead, -ahead * slopes
            return self.cell(x + c * fwd - s * left, y + s * fwd + c * left)

        rows = np.asarray(boundary, np.float64) * self.cam.height
        # the uppermost floor row sees floor, the row above it does not: the floor ends between the
        # two rows' floor points, a span that grows as distance squared (0.1 m at 1 m, 0.4 m at 2 m)
        seen, ends = self._ahead(rows, 0.5), self._ahead(rows, cfg.hit_row)
        nearest = float(self._ahead(np.array([self.cam.height - 1.0]), 0.5)[0])
        step = cfg.cell_m / 2
        t = np.arange(nearest, cfg.range_m, step)
        floor = t[None, :] < np.minimum(seen, cfg.range_m)[:, None] - cfg.cell_m
        if floor.any():
            k, m = np.nonzero(floor)
            i, j = cells(t[m], self.slopes[k])
            # each cell seen as floor counts once a frame: the values are read before any is written
            free, ev = i * self.n + j, self.evidence.reshape(-1)
            ev[free] = np.maximum(ev[free] - 1, -cfg.evidence_max)
        hit = ends <= cfg.range_m
        if hit.any():
            i, j = cells(ends[hit], self.slopes[hit])
            self.evidence[i, j] = np.minimum(self.evidence[i, j] + cfg.hit_weight, cfg.evidence_max)

    def _window(self, p: np.ndarray) -> tuple[slice, slice]:
        """The part of the map worth planning in: the robot, the goal and every hit, 1 m around
        them (beyond it all is unknown, so free: no way round is longer outside it)."""
        hits = self._planned
        (pi, pj), (gi, gj) = self.cell_of(p), self.cell_of(self.goal)
        hi, hj = np.nonzero(hits.any(axis=1))[0], np.nonzero(hits.any(axis=0))[0]
        rows = [pi, gi, *((int(hi[0]), int(hi[-1])) if hi.size else ())]
        cols = [pj, gj, *((int(hj[0]), int(hj[-1])) if hj.size else ())]
        pad = round(1.0 / self.cfg.cell_m)
        return (slice(max(min(rows) - pad, 0), max(rows) + pad + 1),
                slice(max(min(cols) - pad, 0), max(cols) + pad + 1))

    def _stale(self, p: np.ndarray) -> bool:
        """Whether planning anew could give another way: the map changed, the plan is not the
        widest inflation's, the goal went out of sight with no steps planned, or the robot stands
        where the steps did not reach. (Planning every frame regardless gives the same waypoints,
        several times slower.)"""
        if self._level > 0 or not np.array_equal(self._planned, self.hits):
            return True
        if self._dist is None:
            return not self._in_sight(p, self.goal[None])[0]
        return bool(self._dist[self.cell_of(p)] < 0)

    def _plan(self, p: np.ndarray) -> None:
        self._planned = self.hits
        (gi, gj), (pi, pj) = self.cell_of(self.goal), self.cell_of(p)
        rows, cols = self._window(p)
        # every hit lies in the window, 1 m inside its edge: outside it nothing is blocked
        hits = self._planned[rows, cols].astype(np.uint8)
        for level, disc in enumerate(self._discs):
            self._level = level
            blocked = np.zeros_like(self._planned)
            blocked[rows, cols] = cv2.dilate(hits, disc).astype(bool)
            blocked[gi, gj] = False
            self._blocked, self._level, self._dist = blocked, level, None
            if level == 0 and self._in_sight(p, self.goal[None])[0]:
                return  # the goal is in sight: no steps needed while it stays so on this map
            # the steps from the goal as far as the robot (all of the window where it stands in a hit)
            until = None if blocked[pi, pj] else (int(pi) - rows.start, int(pj) - cols.start)
            dist = np.full(blocked.shape, -1, np.int32)
            dist[rows, cols] = wavefront(~blocked[rows, cols], (int(gi) - rows.start, int(gj) - cols.start), until)
            self._dist = dist
            if self._start(p) is not None:
                return

    def _start(self, p: np.ndarray) -> tuple[int, int] | None:
        """The robot's cell, or the nearest with a way when it stands in an inflated hit; None
        when none within 0.4 m has one."""
        assert self._dist is not None
        pi, pj = self.cell_of(p)
        if self._dist[pi, pj] >= 0:
            return pi, pj
        w = 4
        i0, j0 = max(pi - w, 0), max(pj - w, 0)
        ii, jj = np.nonzero(self._dist[i0 : pi + w + 1, j0 : pj + w + 1] >= 0)
        if ii.size == 0:
            return None
        k = int(np.argmin((ii + i0 - pi) ** 2 + (jj + j0 - pj) ** 2))
        return int(ii[k] + i0), int(jj[k] + j0)

    def _in_sight(self, p: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Whether each straight segment p -> point misses the inflated hits (the robot's own
        surroundings, 0.25 m, excepted: it may stand within the inflation of a wall it passes)."""
        d = points - p
        longest = math.sqrt(float((d * d).sum(axis=1).max()))
        samples = 2 + math.ceil(2 * longest / self.cfg.cell_m)  # half-cell steps
        return _segments_clear(self._blocked, p, d, samples, self.x0, self.y0, self.cfg.cell_m, 0.25**2)

    def _path(self, i: int, j: int) -> np.ndarray:
        """Cell centres from (i, j) down the wavefront to the goal, the goal itself last."""
        assert self._dist is not None
        a = np.asarray(descend(self._dist, (i, j)), np.float64)
        pts = np.stack((self.x0 + (a[:, 1] + 0.5) * self.cfg.cell_m, self.y0 + (a[:, 0] + 0.5) * self.cfg.cell_m), 1)
        pts[-1] = self.goal
        return pts

    def waypoint(self, pose: tuple[float, float, float]) -> np.ndarray:
        """Where the policy should drive now (the goal itself where the map has nothing better)."""
        p = np.asarray(pose[:2], np.float64)
        if self._stale(p):
            self._plan(p)
        if self._in_sight(p, self.goal[None])[0]:
            return self.goal
        start = self._start(p)
        if start is None:
            return self.goal  # the map knows no way: the goal, as without one
        pts = self._path(*start)
        along = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
        near = np.nonzero(along <= self.cfg.look_m)[0]
        seen = near[self._in_sight(p, pts[near])]
        return pts[seen[-1]] if seen.size else pts[min(1, len(pts) - 1)]

    def goal_features(self, pose: tuple[float, float, float], boundary: np.ndarray,
                      tracking: bool = True) -> np.ndarray:
        """This frame's (distance, angle + = left) toward the waypoint, after mapping its boundary.
        Without `tracking` the pose is stale (the tracker holds its last one): nothing is mapped,
        and a pose that does not move is no sign of being stuck."""
        if tracking:
            self.observe(pose, boundary)
        distance, self._angle = heading_to(pose, self.waypoint(pose))
        self._poses = [*self._poses[-self.cfg.stuck_frames :], pose] if tracking else []
        return np.array([distance, self._angle], np.float32)

    def wheels(self, wheels: np.ndarray) -> np.ndarray:
        """The policy's wheel commands this frame, or a turn on the spot toward the waypoint where
        the robot is stuck (after `goal_features` of the same frame)."""
        cfg = self.cfg
        if not cfg.unstick:
            return wheels
        if self._turn_left > 0 and abs(self._angle) > cfg.facing_rad:
            self._turn_left -= 1
            s = cfg.turn_speed * math.copysign(1.0, self._angle)
            return np.array([-s, s], np.float32)
        if self._turn_left > 0:
            self._turn_left, self._rest = 0, cfg.stuck_frames
        if self._rest > 0:
            self._rest -= 1
            return wheels
        if len(self._poses) <= cfg.stuck_frames:
            return wheels
        (x0, y0, a0), (x1, y1, a1) = self._poses[0], self._poses[-1]
        stuck = (math.hypot(x1 - x0, y1 - y0) < cfg.stuck_m
                 and abs(math.remainder(a1 - a0, math.tau)) < cfg.stuck_rad and abs(self._angle) > cfg.facing_rad)
        if stuck:
            self._turn_left = cfg.turn_frames
            return self.wheels(wheels)
        return wheels
