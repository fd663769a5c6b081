"""Procedural environments: the spec of one world and its generation from ranges and a seed.

An `EnvSpec` is plain data (rooms, walls, obstacles, start, goal) and fully determines a world;
`generate(seed, ranges)` samples one deterministically, `validate(spec)` checks an explicit one.
Everything solid is a vertical prism standing on the floor (a box or a cylinder), which is what
lets the sensors compute the floor boundary exactly (sim/sensors.py).

Feasibility is checked on an occupancy grid whose cells are blocked when they come closer to any
solid than the robot's turning radius plus half a cell diagonal: a path through free cell centres
(8-connected) then keeps the whole robot clear, however it turns.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numba
import numpy as np

#: Radius of the circle that the robot sweeps when it turns on the spot (m): the chassis corner
#: at (-0.145, 0.085) from the axle midpoint, plus a margin.
ROBOT_RADIUS = 0.17
#: Seeds at or above this number are evaluation seeds; below it, training seeds.
EVAL_SEED_OFFSET = 1_000_000_000
MAX_SEED = 2 * EVAL_SEED_OFFSET

Split = Literal["train", "eval"]


@dataclass(frozen=True)
class Shape:
    """A vertical prism on the floor: a box (half extents) or a cylinder (radius in half_x)."""

    kind: Literal["box", "cylinder"]
    x: float
    y: float
    half_x: float
    half_y: float
    height: float
    yaw: float = 0.0


@dataclass(frozen=True)
class Room:
    x0: float
    y0: float
    x1: float
    y1: float


@dataclass(frozen=True)
class Door:
    """A gap in a wall: centre, width, and whether the wall runs along x."""

    x: float
    y: float
    width: float
    along_x: bool


@dataclass(frozen=True)
class EnvSpec:
    """One world. Angles in radians, lengths in metres, world frame z up."""

    rooms: tuple[Room, ...]
    walls: tuple[Shape, ...]
    doors: tuple[Door, ...]
    obstacles: tuple[Shape, ...]
    start: tuple[float, float, float]  # x, y, yaw
    goal: tuple[float, float]
    seed: int | None = None
    colors: tuple[tuple[float, float, float], ...] = ()  # one per obstacle; empty: default grey

    @property
    def solids(self) -> tuple[Shape, ...]:
        return self.walls + self.obstacles

    def bounds(self) -> tuple[float, float, float, float]:
        return (
            min(r.x0 for r in self.rooms),
            min(r.y0 for r in self.rooms),
            max(r.x1 for r in self.rooms),
            max(r.y1 for r in self.rooms),
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> EnvSpec:
        try:
            return EnvSpec(
                rooms=tuple(Room(**r) for r in d["rooms"]),
                walls=tuple(Shape(**s) for s in d["walls"]),
                doors=tuple(Door(**s) for s in d.get("doors", ())),
                obstacles=tuple(Shape(**s) for s in d["obstacles"]),
                start=tuple(float(v) for v in d["start"]),  # type: ignore[arg-type]
                goal=tuple(float(v) for v in d["goal"]),  # type: ignore[arg-type]
                seed=d.get("seed"),
                colors=tuple(tuple(c) for c in d.get("colors", ())),  # type: ignore[misc]
            )
        except (KeyError, TypeError) as e:
            raise ValueError(
                f"not an EnvSpec dict ({e}); expected keys rooms, walls, obstacles, start, goal"
            ) from e


@dataclass(frozen=True)
class Ranges:
    """Ranges that `generate` samples from (inclusive, uniform unless said otherwise)."""

    rooms: tuple[int, int] = (1, 4)
    room_size: tuple[float, float] = (2.5, 5.0)  # side length of a room (m)
    wall_height: tuple[float, float] = (0.4, 1.0)
    wall_thickness: float = 0.1
    door_width: tuple[float, float] = (0.8, 1.1)
    extra_door_prob: float = 0.3  # doors beyond the ones that connect all rooms
    obstacles_per_room: tuple[int, int] = (0, 4)
    obstacle_size: tuple[float, float] = (0.1, 0.6)  # box side or cylinder diameter (m)
    obstacle_height: tuple[float, float] = (0.05, 0.8)  # some below the 0.1 m camera
    cylinder_prob: float = 0.5
    min_start_goal: float = 2.0
    grid_resolution: float = 0.05

    def __post_init__(self) -> None:
        if self.rooms[0] < 1 or self.rooms[1] < self.rooms[0]:
            raise ValueError(f"rooms range {self.rooms} must be 1 <= lo <= hi")
        if self.door_width[0] < 2 * ROBOT_RADIUS + 2 * self.grid_resolution:
            raise ValueError(
                f"door width {self.door_width[0]} m is too narrow for the robot "
                f"(needs > {2 * ROBOT_RADIUS + 2 * self.grid_resolution:.2f} m)"
            )


# --- seeds -------------------------------------------------------------------------------------


def split_of(seed: int) -> Split:
    if not 0 <= seed < MAX_SEED:
        raise ValueError(f"seed {seed} outside [0, {MAX_SEED})")
    return "eval" if seed >= EVAL_SEED_OFFSET else "train"


def split_seeds(split: Split, n: int, first: int = 0) -> list[int]:
    """The first n seeds of a split, after skipping `first`; the two splits never overlap."""
    base = EVAL_SEED_OFFSET if split == "eval" else 0
    if first + n > EVAL_SEED_OFFSET:
        raise ValueError(f"a split holds {EVAL_SEED_OFFSET} seeds; asked for up to {first + n}")
    return list(range(base + first, base + first + n))


def sample_seed(rng: np.random.Generator, split: Split) -> int:
    base = EVAL_SEED_OFFSET if split == "eval" else 0
    return base + int(rng.integers(0, EVAL_SEED_OFFSET))


# --- geometry ----------------------------------------------------------------------------------


def distance_to_shape(s: Shape, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Horizontal distance (m) from points to the footprint of a shape; 0 inside."""
    dx, dy = px - s.x, py - s.y
    if s.kind == "cylinder":
        return np.maximum(np.hypot(dx, dy) - s.half_x, 0.0)
    c, sn = math.cos(s.yaw), math.sin(s.yaw)
    lx = np.abs(c * dx + sn * dy) - s.half_x
    ly = np.abs(-sn * dx + c * dy) - s.half_y
    return np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))


def clearance(spec: EnvSpec, x: float, y: float) -> float:
    """Exact distance from a point to the nearest solid (m)."""
    px, py = np.array([x]), np.array([y])
    return float(min(distance_to_shape(s, px, py)[0] for s in spec.solids))


def _footprint_radius(s: Shape) -> float:
    return s.half_x if s.kind == "cylinder" else math.hypot(s.half_x, s.half_y)


@dataclass(frozen=True)
class Grid:
    """Occupancy grid: free[i, j] is the cell centred at (x0 + (j + .5) res, y0 + (i + .5) res)."""

    x0: float
    y0: float
    res: float
    free: np.ndarray  # bool (rows = y, cols = x)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        return int((y - self.y0) / self.res), int((x - self.x0) / self.res)

    def centre(self, i: int, j: int) -> tuple[float, float]:
        return self.x0 + (j + 0.5) * self.res, self.y0 + (i + 0.5) * self.res


def occupancy(spec: EnvSpec, res: float = 0.05, radius: float = ROBOT_RADIUS) -> Grid:
    """Cells where the robot's turning circle is clear of every solid (walls keep it inside)."""
    bx0, by0, bx1, by1 = spec.bounds()
    nx, ny = math.ceil((bx1 - bx0) / res), math.ceil((by1 - by0) / res)
    inflate = radius + res * math.sqrt(0.5)
    blocked = np.zeros((ny, nx), dtype=bool)
    for s in spec.solids:
        # Only the window around a shape can be within `inflate` of it.
        r = _footprint_radius(s) + inflate
        j0, j1 = max(int((s.x - r - bx0) / res), 0), min(int((s.x + r - bx0) / res) + 1, nx)
        i0, i1 = max(int((s.y - r - by0) / res), 0), min(int((s.y + r - by0) / res) + 1, ny)
        if j0 >= j1 or i0 >= i1:
            continue
        # A row and a column of cell centres broadcast to the window (no meshgrid copies).
        xs = bx0 + (np.arange(j0, j1) + 0.5) * res
        ys = by0 + (np.arange(i0, i1) + 0.5) * res
        blocked[i0:i1, j0:j1] |= distance_to_shape(s, xs[None, :], ys[:, None]) < inflate
    # Cells of the bounding box outside every room (an L-shaped layout) are not floor.
    inside = np.zeros_like(blocked)
    for room in spec.rooms:
        j0, j1 = int((room.x0 - bx0) / res), math.ceil((room.x1 - bx0) / res)
        i0, i1 = int((room.y0 - by0) / res), math.ceil((room.y1 - by0) / res)
        inside[i0:i1, j0:j1] = True
    return Grid(bx0, by0, res, inside & ~blocked)


def segments_free(grid: Grid, a: np.ndarray, b: np.ndarray, samples: int = 64) -> np.ndarray:
    """Whether each straight segment from point `a` [2] to the points `b` [m, 2] runs on free cells
    only (`samples` points along each): the robot could drive it straight."""
    t = np.linspace(0.0, 1.0, samples)
    seg = a + (np.asarray(b)[:, None, :] - a) * t[None, :, None]  # [m, samples, 2]
    cj = np.clip(((seg[..., 0] - grid.x0) / grid.res).astype(int), 0, grid.free.shape[1] - 1)
    ci = np.clip(((seg[..., 1] - grid.y0) / grid.res).astype(int), 0, grid.free.shape[0] - 1)
    return grid.free[ci, cj].all(axis=1)


def _components(grid: Grid) -> np.ndarray:
    _, labels = cv2.connectedComponents(grid.free.astype(np.uint8), connectivity=8)
    return labels


def wavefront(free: np.ndarray, source: tuple[int, int], until: tuple[int, int] | None = None) -> np.ndarray:
    """8-connected breadth-first steps from `source` over the `free` cells (-1 where not reached);
    it stops once the layer that reaches `until` is complete."""
    ui, uj = until if until is not None else (-1, -1)
    return _breadth_first(np.ascontiguousarray(free, dtype=np.bool_), int(source[0]), int(source[1]), int(ui), int(uj))


@numba.njit(cache=True, nogil=True)
def _breadth_first(free: np.ndarray, si: int, sj: int, ui: int, uj: int) -> np.ndarray:
    # compiled: the waypoints plan anew most frames, and a wavefront of OpenCV dilations took ~2 ms
    h, w = free.shape
    dist = np.full((h, w), -1, np.int32)
    dist[si, sj] = 0
    queue = np.empty(h * w + 1, np.int32)  # cells as i * w + j, layer after layer
    queue[0] = si * w + sj
    head, tail = 0, 1
    while head < tail and not (ui >= 0 and dist[ui, uj] >= 0):
        end = tail
        while head < end:
            i, j = queue[head] // w, queue[head] % w
            head += 1
            for ni in range(max(i - 1, 0), min(i + 2, h)):
                for nj in range(max(j - 1, 0), min(j + 2, w)):
                    if dist[ni, nj] < 0 and free[ni, nj]:
                        dist[ni, nj] = dist[i, j] + 1
                        queue[tail] = ni * w + nj
                        tail += 1
    return dist


def descend(dist: np.ndarray, cell: tuple[int, int]) -> np.ndarray:
    """The cells [k, 2] (i, j) from `cell` (reached by a `wavefront`) down its steps to the source,
    at each step to the first neighbour one step nearer, straight ones first."""
    return _descend(np.ascontiguousarray(dist, dtype=np.int32), int(cell[0]), int(cell[1]), _STEPS)


#: The 8 neighbours of a grid cell, straight ones first.
_STEPS = np.array(((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)), np.int64)


@numba.njit(cache=True, nogil=True)
def _descend(dist: np.ndarray, i: int, j: int, steps: np.ndarray) -> np.ndarray:
    h, w = dist.shape
    path = np.empty((max(dist[i, j], 0) + 1, 2), np.int64)
    path[0] = i, j
    k = 0
    while dist[i, j] > 0:
        want, found = dist[i, j] - 1, False
        for d in range(len(steps)):
            ni, nj = i + steps[d, 0], j + steps[d, 1]
            if 0 <= ni < h and 0 <= nj < w and dist[ni, nj] == want:
                i, j, found = ni, nj, True
                break
        if not found:  # not a wavefront's field: no way down from here
            raise ValueError("descend: no neighbour one step nearer the source")
        k += 1
        path[k] = i, j
    return path


def plan_path(spec: EnvSpec, res: float = 0.05) -> list[tuple[float, float]]:
    """A collision-free path (cell centres, 8-connected) from start to goal.

    Raises ValueError when there is none. A breadth-first wavefront from the start, then a
    walk back down the distance field.
    """
    grid = occupancy(spec, res)
    si, sj = grid.cell(*spec.start[:2])
    gi, gj = grid.cell(*spec.goal)
    for name, (i, j) in (("start", (si, sj)), ("goal", (gi, gj))):
        if not (0 <= i < grid.free.shape[0] and 0 <= j < grid.free.shape[1]) or not grid.free[i, j]:
            raise ValueError(f"{name} {spec.start[:2] if name == 'start' else spec.goal} is not free")
    dist = wavefront(grid.free, (si, sj), until=(gi, gj))
    if dist[gi, gj] < 0:
        raise ValueError(f"no path from start {spec.start[:2]} to goal {spec.goal}")
    return [grid.centre(int(i), int(j)) for i, j in descend(dist, (gi, gj))[::-1]]


def shortest_path_length(spec: EnvSpec) -> float:
    """Length of the grid path of sim.envspec.plan_path after string pulling: from each corner,
    straight to the farthest later path point in sight on the robot-sized occupancy grid (the
    8-connected grid path itself is up to ~8% longer than the free-space optimum)."""
    path = np.asarray(plan_path(spec))
    grid = occupancy(spec)
    i, length = 0, 0.0
    while i < len(path) - 1:
        seen = np.nonzero(segments_free(grid, path[i], path[i + 1 :]))[0]
        j = i + 1 + (int(seen[-1]) if seen.size else 0)
        length += float(np.linalg.norm(path[j] - path[i]))
        i = j
    return length


def validate(spec: EnvSpec, min_start_goal: float = 2.0) -> None:
    """Raise ValueError unless start and goal are free, far enough apart and connected."""
    d = math.dist(spec.start[:2], spec.goal)
    if d < min_start_goal:
        raise ValueError(f"start and goal are {d:.2f} m apart; at least {min_start_goal} m needed")
    plan_path(spec)


# --- generation --------------------------------------------------------------------------------


def _grow_layout(rng: np.random.Generator, n: int) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """n grid cells grown from (0, 0) by adding neighbours; returns cells and the tree edges."""
    cells = [(0, 0)]
    edges: list[tuple[int, int]] = []
    while len(cells) < n:
        options = [
            (k, (c[0] + dc, c[1] + dr))
            for k, c in enumerate(cells)
            for dc, dr in ((1, 0), (0, 1), (-1, 0), (0, -1))
            if (c[0] + dc, c[1] + dr) not in cells
        ]
        k, new = options[int(rng.integers(len(options)))]
        cells.append(new)
        edges.append((k, len(cells) - 1))
    return cells, edges


def _wall(x0: float, y0: float, x1: float, y1: float, t: float, h: float) -> Shape:
    """A wall box along an axis-aligned segment, lengthened by t/2 at both ends to close corners."""
    if y0 == y1:
        return Shape("box", (x0 + x1) / 2, y0, abs(x1 - x0) / 2 + t / 2, t / 2, h)
    return Shape("box", x0, (y0 + y1) / 2, t / 2, abs(y1 - y0) / 2 + t / 2, h)


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _layout(rng: np.random.Generator, r: Ranges) -> tuple[list[Room], list[Shape], list[Door]]:
    n = int(rng.integers(r.rooms[0], r.rooms[1] + 1))
    cells, tree = _grow_layout(rng, n)
    cmin, rmin = min(c for c, _ in cells), min(w for _, w in cells)
    cells = [(c - cmin, w - rmin) for c, w in cells]
    ncol, nrow = max(c for c, _ in cells) + 1, max(w for _, w in cells) + 1
    xs = np.concatenate([[0.0], np.cumsum([_u(rng, r.room_size) for _ in range(ncol)])])
    ys = np.concatenate([[0.0], np.cumsum([_u(rng, r.room_size) for _ in range(nrow)])])
    # Centre the layout on the origin.
    xs -= xs[-1] / 2
    ys -= ys[-1] / 2
    rooms = [Room(xs[c], ys[w], xs[c + 1], ys[w + 1]) for c, w in cells]
    h = _u(rng, r.wall_height)
    t = r.wall_thickness
    index = {c: k for k, c in enumerate(cells)}
    tree_pairs = {frozenset((cells[a], cells[b])) for a, b in tree}
    walls: list[Shape] = []
    doors: list[Door] = []
    for (c, w), room in zip(cells, rooms, strict=True):
        # Each side: (neighbour cell, segment). Shared sides are handled by the cell left/below.
        sides = (
            ((c, w - 1), (room.x0, room.y0, room.x1, room.y0)),
            ((c, w + 1), (room.x0, room.y1, room.x1, room.y1)),
            ((c - 1, w), (room.x0, room.y0, room.x0, room.y1)),
            ((c + 1, w), (room.x1, room.y0, room.x1, room.y1)),
        )
        for nb, (x0, y0, x1, y1) in sides:
            if nb not in index:
                walls.append(_wall(x0, y0, x1, y1, t, h))
                continue
            if nb < (c, w):
                continue
            door = frozenset(((c, w), nb)) in tree_pairs or rng.random() < r.extra_door_prob
            if not door:
                walls.append(_wall(x0, y0, x1, y1, t, h))
                continue
            dw = _u(rng, r.door_width)
            along_x = y0 == y1
            a, b = (x0, x1) if along_x else (y0, y1)
            margin = dw / 2 + t + 0.1
            m = float(rng.uniform(a + margin, b - margin))
            if along_x:
                doors.append(Door(m, y0, dw, True))
                walls += [
                    _wall(x0, y0, m - dw / 2 - t / 2, y0, t, h),
                    _wall(m + dw / 2 + t / 2, y0, x1, y0, t, h),
                ]
            else:
                doors.append(Door(x0, m, dw, False))
                walls += [
                    _wall(x0, y0, x0, m - dw / 2 - t / 2, t, h),
                    _wall(x0, m + dw / 2 + t / 2, x0, y1, t, h),
                ]
    return rooms, walls, doors


def _obstacles(rng: np.random.Generator, r: Ranges, rooms: list[Room], doors: list[Door]) -> list[Shape]:
    out: list[Shape] = []
    for room in rooms:
        for _ in range(int(rng.integers(r.obstacles_per_room[0], r.obstacles_per_room[1] + 1))):
            for _try in range(20):
                size = _u(rng, r.obstacle_size)
                height = _u(rng, r.obstacle_height)
                if rng.random() < r.cylinder_prob:
                    s_half = (size / 2, size / 2)
                    kind: Literal["box", "cylinder"] = "cylinder"
                    yaw = 0.0
                else:
                    s_half = (size / 2, _u(rng, r.obstacle_size) / 2)
                    kind = "box"
                    yaw = float(rng.uniform(-math.pi, math.pi))
                rad = math.hypot(*s_half) if kind == "box" else s_half[0]
                m = rad + r.wall_thickness / 2 + 0.05
                if room.x1 - room.x0 < 2 * m or room.y1 - room.y0 < 2 * m:
                    continue
                x, y = (
                    float(rng.uniform(room.x0 + m, room.x1 - m)),
                    float(rng.uniform(room.y0 + m, room.y1 - m)),
                )
                # Keep doorways passable and obstacles apart (no hidden pockets of overlap).
                if any(math.hypot(x - d.x, y - d.y) < rad + d.width for d in doors):
                    continue
                if any(math.hypot(x - o.x, y - o.y) < rad + _footprint_radius(o) + 0.05 for o in out):
                    continue
                out.append(Shape(kind, x, y, s_half[0], s_half[1], height, yaw))
                break
    return out


def start_goal_cells(spec: EnvSpec, ranges: Ranges | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """Centres (x, y) of the free cells of the largest connected free region, where starts and
    goals are drawn; None when no cell is free."""
    r = ranges or Ranges()
    grid = occupancy(spec, r.grid_resolution)
    labels = _components(grid)
    counts = np.bincount(labels[grid.free].ravel())
    if counts.size == 0:
        return None
    ii, jj = np.nonzero(labels == int(np.argmax(counts)))
    return grid.x0 + (jj + 0.5) * grid.res, grid.y0 + (ii + 0.5) * grid.res


def _pick_start_goal(
    rng: np.random.Generator, cells: tuple[np.ndarray, np.ndarray], min_start_goal: float
) -> tuple[int, int] | None:
    """Indices of a start and a goal cell at least `min_start_goal` apart (20 tries)."""
    cx, cy = cells
    for _pick in range(20):
        k = int(rng.integers(cx.size))
        far = np.nonzero(np.hypot(cx - cx[k], cy - cy[k]) >= min_start_goal)[0]
        if far.size:
            return k, int(far[rng.integers(far.size)])
    return None


def new_start_goal(
    spec: EnvSpec, rng: np.random.Generator, cells: tuple[np.ndarray, np.ndarray], ranges: Ranges | None = None
) -> EnvSpec:
    """The same world with another start and goal, drawn as `generate` draws them (connected,
    at least `min_start_goal` apart) from `cells` (see `start_goal_cells`)."""
    r = ranges or Ranges()
    pick = _pick_start_goal(rng, cells, r.min_start_goal)
    if pick is None:
        raise RuntimeError(f"world of seed {spec.seed}: no start and goal {r.min_start_goal} m apart")
    (k, g), (cx, cy) = pick, cells
    start = (float(cx[k]), float(cy[k]), float(rng.uniform(-math.pi, math.pi)))
    return dataclasses.replace(spec, start=start, goal=(float(cx[g]), float(cy[g])))


def generate(seed: int, ranges: Ranges | None = None) -> EnvSpec:
    """Sample a feasible world deterministically from `seed` (same seed, same world)."""
    return generate_with_cells(seed, ranges)[0]


def generate_with_cells(seed: int, ranges: Ranges | None = None) -> tuple[EnvSpec, tuple[np.ndarray, np.ndarray]]:
    """`generate`, and the world's `start_goal_cells` that it computed on the way."""
    r = ranges or Ranges()
    rng = np.random.default_rng(seed)
    for _attempt in range(50):
        rooms, walls, doors = _layout(rng, r)
        obstacles = _obstacles(rng, r, rooms, doors)
        draft = EnvSpec(
            tuple(rooms), tuple(walls), tuple(doors), tuple(obstacles), (0.0, 0.0, 0.0), (0.0, 0.0)
        )
        cells = start_goal_cells(draft, r)
        if cells is None:
            continue
        pick = _pick_start_goal(rng, cells, r.min_start_goal)
        if pick is None:
            continue
        (k, g), (cx, cy) = pick, cells
        colors = tuple(tuple(float(v) for v in rng.uniform(0.15, 0.95, 3)) for _ in obstacles)
        spec = dataclasses.replace(
            draft,
            start=(float(cx[k]), float(cy[k]), float(rng.uniform(-math.pi, math.pi))),
            goal=(float(cx[g]), float(cy[g])),
            seed=seed,
            colors=colors,  # type: ignore[arg-type]
        )
        return spec, cells
    raise RuntimeError(f"seed {seed}: no feasible world in 50 attempts; widen the ranges {r}")


__all__ = [
    "EVAL_SEED_OFFSET",
    "ROBOT_RADIUS",
    "Door",
    "EnvSpec",
    "Grid",
    "Ranges",
    "Room",
    "Shape",
    "clearance",
    "distance_to_shape",
    "generate",
    "generate_with_cells",
    "new_start_goal",
    "occupancy",
    "plan_path",
    "sample_seed",
    "split_of",
    "split_seeds",
    "start_goal_cells",
    "validate",
]
