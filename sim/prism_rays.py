"""Exact ray casts against a world's solids in two dimensions, compiled with numba.

Every solid of a world is a vertical prism standing on the floor (a box turned about z, or an
upright cylinder), and the camera is level, so a ray in the vertical plane of an image column
meets a solid exactly where the column's horizontal line crosses the solid's footprint: the
interval [a, b] of forward depth (m) between entering and leaving it. From those intervals:

- the depth ray of the column (at camera height h) ends at the nearest a of the solids taller
  than h;
- the pixel ray of row slope q (q > 0 below the horizon; it sinks to h - q z at depth z and
  meets the floor at z = h / q) is kept from the floor by a solid of top H exactly when it
  reaches the solid before the floor (q < h / a) and is lower than H where it leaves it or
  lands (q > (h - H) / b). So the rows that see floor are those whose q lies outside every
  interval ((h - H) / b, h / a], and the uppermost of them is found by stepping past the
  intervals that hold the current row, from the first row below the horizon.

This is what `mj_multiRay` would give ray by ray (tests/sim/test_sensors.py checks it pixel by
pixel against MuJoCo), at about a tenth of the cost: a few microseconds per control step, where a
batched MuJoCo call costs ~5 us of set-up plus ~0.2 us per ray and low obstacles need a second
pass and per-pixel rays.
"""

from __future__ import annotations

import math

import mujoco
import numba
import numpy as np

#: Columns of `prisms`: footprint centre (m), cos and sin of its yaw, half extents (m; a
#: cylinder has its radius in both and is marked by KIND), top (m), bounding radius (m), kind.
CX, CY, COS, SIN, HALF_X, HALF_Y, TOP, RADIUS, KIND = range(9)
BOX, CYLINDER = 0.0, 1.0
_MJ_BOX, _MJ_CYLINDER = int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_CYLINDER)


def prisms(model: mujoco.MjModel, data: mujoco.MjData, groups: np.ndarray) -> np.ndarray:
    """The footprints of the world's solids (boxes and cylinders in `groups`), one row each.

    The solids are static (children of the world body), so this is read once per world."""
    rows = []
    for g in range(model.ngeom):
        kind = int(model.geom_type[g])
        if not groups[model.geom_group[g]] or kind not in (_MJ_BOX, _MJ_CYLINDER):
            continue
        x, y, z = data.geom_xpos[g]
        rot = data.geom_xmat[g].reshape(3, 3)
        size = model.geom_size[g]
        if kind == _MJ_BOX:
            hx, hy, hz, k, radius = size[0], size[1], size[2], BOX, math.hypot(size[0], size[1])
        else:
            hx, hy, hz, k, radius = size[0], size[0], size[1], CYLINDER, size[0]
        rows.append((x, y, rot[0, 0], rot[1, 0], hx, hy, z + hz, radius, k))
    return np.array(rows, dtype=np.float64).reshape(-1, 9)


@numba.njit(cache=True, nogil=True)
def _footprint(cylinder: bool, half_x: float, half_y: float, lx: float, ly: float, ux: float, uy: float):
    """Entry and exit (in units of the direction's length) of the line (lx, ly) + t (ux, uy),
    given in the frame of a footprint centred at the origin; (inf, -inf) when it misses."""
    if cylinder:
        a2 = ux * ux + uy * uy
        b = lx * ux + ly * uy
        disc = b * b - a2 * (lx * lx + ly * ly - half_x * half_x)
        if disc <= 0.0:
            return math.inf, -math.inf
        root = math.sqrt(disc)
        return (-b - root) / a2, (-b + root) / a2
    enter, leave = -math.inf, math.inf
    if ux == 0.0:
        if abs(lx) > half_x:
            return math.inf, -math.inf
    else:
        t0, t1 = (-half_x - lx) / ux, (half_x - lx) / ux
        enter, leave = min(t0, t1), max(t0, t1)
    if uy == 0.0:
        if abs(ly) > half_y:
            return math.inf, -math.inf
    else:
        t0, t1 = (-half_y - ly) / uy, (half_y - ly) / uy
        enter, leave = max(enter, min(t0, t1)), min(leave, max(t0, t1))
    if enter >= leave:
        return math.inf, -math.inf
    return enter, leave


#: Rows of the `rays` table: per ray its slope (right per metre forward), its length per metre
#: forward (sqrt(1 + slope^2)), and for depth rays the factor from forward depth to the output.
SLOPE, LENGTH, SCALE = range(3)


def ray_table(slopes: np.ndarray, depth_scale: np.ndarray) -> np.ndarray:
    """The `rays` argument of `cast`: image columns first, then the depth rays (len(depth_scale))."""
    slopes = np.asarray(slopes, dtype=np.float64)
    scale = np.zeros_like(slopes)
    scale[slopes.size - len(depth_scale):] = depth_scale
    return np.stack([slopes, np.sqrt(1 + slopes**2), scale])


@numba.njit(cache=True, nogil=True)
def cast(
    solids: np.ndarray,
    position: np.ndarray,
    xmat: np.ndarray,
    rays: np.ndarray,
    horizon: float,
    focal_y: float,
    height: int,
    scratch: np.ndarray,
    rows: np.ndarray,
    depth: np.ndarray,
) -> None:
    """Cast the rays of the camera at `position` (m) with orientation `xmat` (MuJoCo's row-major
    cam_xmat; the camera looks along -z, x right). Ray i goes along forward + slope right (see
    `ray_table`); the first rows.size rays are image columns, the rest depth rays. Fills `rows`
    (each column's uppermost floor row, `height` when none sees floor; pixel row v has row slope
    (v - horizon) / focal_y) and `depth` (each depth ray's forward depth at camera height times
    its scale, at most 1; 1 on a miss). scratch: (8, number of solids), overwritten."""
    px, py, h = position[0], position[1], position[2]
    fx, fy, rx, ry = -xmat[2], -xmat[5], xmat[0], xmat[3]
    n_columns = rows.size
    n = solids.shape[0]
    # Each solid's frame: the camera's position (lx, ly) and its forward and right vectors
    # in it, so that ray i runs along forward + slope_i right there too.
    lx, ly, ffx, ffy, frx, fry, lo, hi = scratch
    for j in range(n):
        cos, sin = solids[j, COS], solids[j, SIN]
        ox, oy = px - solids[j, CX], py - solids[j, CY]
        lx[j], ly[j] = cos * ox + sin * oy, cos * oy - sin * ox
        ffx[j], ffy[j] = cos * fx + sin * fy, cos * fy - sin * fx
        frx[j], fry[j] = cos * rx + sin * ry, cos * ry - sin * rx
    first_row = math.floor(horizon) + 1
    for i in range(rays.shape[1]):
        slope, length = rays[SLOPE, i], rays[LENGTH, i]
        near = math.inf
        m = 0
        for j in range(n):
            ux, uy = ffx[j] + slope * frx[j], ffy[j] + slope * fry[j]
            # A ray that passes the solid's bounding circle, or has it behind, cannot meet it.
            reach = solids[j, RADIUS] * length
            if abs(lx[j] * uy - ly[j] * ux) > reach or lx[j] * ux + ly[j] * uy > reach:
                continue
            a, b = _footprint(solids[j, KIND] == CYLINDER, solids[j, HALF_X], solids[j, HALF_Y], lx[j], ly[j], ux, uy)
            if b <= 0.0:
                continue
            a = max(a, 0.0)
            top = solids[j, TOP]
            if top > h and a < near:
                near = a
            if i < n_columns:
                lo[m] = (h - top) / b
                hi[m] = h / a if a > 0.0 else math.inf
                m += 1
        if i >= n_columns:
            depth[i - n_columns] = min(near * rays[SCALE, i], 1.0)
        else:
            v = first_row
            moved = True
            while moved and v < height:
                moved = False
                q = (v - horizon) / focal_y
                for j in range(m):
                    if lo[j] < q <= hi[j]:
                        v = height if hi[j] == math.inf else max(v + 1, math.floor(horizon + focal_y * hi[j]) + 1)
                        moved = True
                        break
            rows[i] = min(v, height)
