import dataclasses
import math

import mujoco
import numpy as np
import pytest

from sim.camera import CameraIntrinsics
from sim.envspec import Shape, clearance, generate, occupancy
from sim.render import CameraRenderer, mask_boundary
from sim.sensors import RayCaster, floor_boundary
from sim.world import WORLD_GROUPS, build, merged_walls


@pytest.fixture(scope="module")
def renderers():
    made: dict[tuple[int, int], CameraRenderer] = {}

    def get(cam: CameraIntrinsics) -> CameraRenderer:
        key = (cam.width, cam.height)
        if key not in made:
            made[key] = CameraRenderer(*key)
        return made[key]

    yield get
    for r in made.values():
        r.close()


def _place(world, x, y, yaw):
    world.data.qpos[0:4] = (x, y, 0.0, yaw)
    mujoco.mj_forward(world.model, world.data)


def _compare(world, renderer):
    rays = floor_boundary(world)
    _, floor = renderer.depth_floor(world)
    return rays, mask_boundary(floor)


def _check_columns(rays, rendered):
    diff = np.abs(rays - rendered)
    # Column by column within 2 px, except where a pixel centre falls on an object's silhouette
    # edge: there the rasteriser and the exact ray may disagree, so the neighbouring column must
    # agree instead.
    near = np.min([np.abs(rays - np.roll(rendered, k)) for k in (-1, 0, 1)], axis=0)
    assert near.max() <= 2, (
        f"columns {np.nonzero(near > 2)[0]}: rays {rays[near > 2]} render {rendered[near > 2]}"
    )
    assert (diff <= 2).mean() >= 0.98, f"only {(diff <= 2).mean():.1%} of columns within 2 px"


CAMERAS = [CameraIntrinsics(), CameraIntrinsics(160, 90, 110.0, 90.0, 72.5, 52.0)]


@pytest.mark.parametrize("cam", CAMERAS, ids=["default", "offcentre"])
def test_floor_boundary_from_rays_matches_rendered_segmentation(cam, renderers):
    renderer = renderers(cam)
    low_seen = 0
    for seed in range(8):
        world = build(generate(seed), cam)
        low_seen += world.has_low_obstacles
        grid = occupancy(world.spec)
        ii, jj = np.nonzero(grid.free)
        rng = np.random.default_rng(seed)
        for k in rng.choice(ii.size, 4, replace=False):
            _place(world, *grid.centre(ii[k], jj[k]), rng.uniform(-math.pi, math.pi))
            _check_columns(*_compare(world, renderer))
    assert low_seen >= 2, "the sample must include worlds with obstacles below the camera"


def test_floor_boundary_sees_floor_behind_a_low_obstacle(make_room, renderers):
    # A 5 cm box 0.6 m ahead, a wall 2.9 m ahead: the floor shows between them, above the box.
    low = Shape("box", -1.9, 0.0, 0.1, 0.3, 0.05)
    world = build(make_room((-2.6, 0.0, 0.0), (2.0, 0.0), (low,)))
    rays, rendered = _compare(world, renderers(world.intrinsics))
    _check_columns(rays, rendered)
    cam = world.intrinsics
    centre = cam.width // 2
    box_front = math.floor(cam.cy - 0.5 + cam.fy * 0.1 / (low.x - low.half_x - world.data.cam_xpos[0][0])) + 1
    assert rays[centre] < box_front - 10, "the floor behind the box must be the boundary"


def test_depth_rays_and_sonar_measure_the_wall(make_room):
    world = build(make_room((0.0, 0.0, 0.0), (2.0, 1.0)))
    caster = RayCaster(world.intrinsics, np.arange(0, 160, 5), n_depth=11, depth_range=5.0)
    caster.cast(world)
    cam_x = world.data.cam_xpos[world.camera][0]
    to_wall = 3.0 - 0.05 - cam_x
    assert caster.depth[5] == pytest.approx(to_wall / 5.0, abs=1e-4)
    # The outer rays are slanted: they reach the wall later, or a side wall.
    assert np.all(caster.depth >= caster.depth[5] - 1e-6) and np.all(caster.depth <= 1.0)
    mujoco.mj_forward(world.model, world.data)
    sonar_x = world.data.site_xpos[world.model.site("sonar").id][0]
    assert world.read("sonar")[0] == pytest.approx(3.0 - 0.05 - sonar_x, abs=1e-4)


def test_camera_intrinsics_reach_the_renderer(make_room, renderers):
    # A thin post at a known point must be drawn where the pinhole model of the intrinsics puts
    # it: the columns at the post's depth centre on u = cx + fx * x / z and span 2 fx r / z.
    cam = CAMERAS[1]
    post = Shape("cylinder", 2.0, -0.4, 0.04, 0.04, 0.5)
    world = build(make_room((0.0, 0.0, 0.0), (2.0, 1.0), (post,)), cam)
    depth, _ = renderers(cam).depth_floor(world)
    z = post.x - world.data.cam_xpos[world.camera][0]
    on_post = np.abs(depth[: int(cam.cy) - 2] - (z - post.half_x)) < 0.05
    cols = np.nonzero(on_post.any(axis=0))[0]
    u = cam.cx + cam.fx * (-post.y) / z
    assert cols.size >= 2
    assert abs(cols.mean() + 0.5 - u) < 0.75
    assert cols.size == pytest.approx(2 * cam.fx * post.half_x / z, abs=1.5)


def _first_floor_rows(world):
    """The definition of the floor boundary, by brute force: per column, the first row whose
    pixel ray (from the camera centre) meets the floor; the image height if none does."""
    cam, d = world.intrinsics, world.data
    rot = d.cam_xmat[world.camera].reshape(3, 3)
    s, t = np.meshgrid(cam.column_slopes(), cam.row_slopes())  # (rows, columns)
    dirs = s[..., None] * rot[:, 0] - t[..., None] * rot[:, 1] - rot[:, 2]
    n = dirs.shape[0] * dirs.shape[1]
    geom, dist = np.empty(n, dtype=np.int32), np.empty(n)
    mujoco.mj_multiRay(
        world.model, d, d.cam_xpos[world.camera], dirs.reshape(-1), WORLD_GROUPS, 1, -1, geom, dist, None, n, 1e6
    )
    floor = (geom == world.floor_geom).reshape(dirs.shape[:2])
    return np.where(floor.any(axis=0), floor.argmax(axis=0), cam.height)


@pytest.mark.parametrize(
    "cam",
    [*CAMERAS, CameraIntrinsics(160, 90, 80.0, 80.0, 80.0, 45.5)],
    ids=["default", "offcentre", "integer-horizon"],
)
def test_fast_floor_boundary_equals_the_first_floor_row_of_every_column(cam):
    # The per-step boundary (one horizontal ray per column turned into a row by a lookup, a
    # floor-level pass for low obstacles) must give exactly the first pixel row that sees floor.
    low_poses = 0
    for seed in range(10):
        world = build(generate(seed), cam)
        grid = occupancy(world.spec)
        ii, jj = np.nonzero(grid.free)
        rng = np.random.default_rng(seed)
        for k in rng.choice(ii.size, 5, replace=False):
            _place(world, *grid.centre(ii[k], jj[k]), rng.uniform(-math.pi, math.pi))
            fast, ref = floor_boundary(world), _first_floor_rows(world)
            assert np.array_equal(fast, ref), f"seed {seed}: columns {np.nonzero(fast != ref)[0]}"
            low_poses += world.has_low_obstacles
    assert low_poses >= 10, "the sample must include worlds with obstacles below the camera"


def test_depth_rays_equal_mujocos_own_ray_casts():
    # The compiled 2D casts (sim/prism_rays.py) against mj_multiRay from the camera, ray by ray,
    # in generated worlds (walls, turned boxes, cylinders, low obstacles).
    turned = 0
    for seed in range(10):
        world = build(generate(seed))
        turned += sum(o.kind == "box" and o.yaw != 0.0 for o in world.spec.obstacles)
        caster = RayCaster(world.intrinsics, np.arange(0, 160, 5), n_depth=11, depth_range=5.0)
        grid = occupancy(world.spec)
        ii, jj = np.nonzero(grid.free)
        rng = np.random.default_rng(seed)
        for k in rng.choice(ii.size, 5, replace=False):
            _place(world, *grid.centre(ii[k], jj[k]), rng.uniform(-math.pi, math.pi))
            caster.cast(world)
            d = world.data
            rot = d.cam_xmat[world.camera].reshape(3, 3)
            slopes = caster._rays[0, 32:]
            dirs = np.outer(slopes, rot[:, 0]) - rot[:, 2]
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
            geom, dist = np.empty(11, dtype=np.int32), np.empty(11)
            mujoco.mj_multiRay(
                world.model, d, d.cam_xpos[world.camera], dirs.reshape(-1), WORLD_GROUPS, 1, -1, geom, dist, None,
                11, 1e6,
            )  # fmt: skip
            ref = np.where(dist < 0, 1.0, np.minimum(dist / 5.0, 1.0))
            np.testing.assert_allclose(caster.depth, ref, atol=1e-6, err_msg=f"seed {seed}")
    assert turned >= 3, "the sample must include turned boxes"


def test_merged_walls_are_the_same_solid_in_fewer_boxes():
    merged_total = walls_total = 0
    for seed in range(40):
        spec = generate(seed)
        merged = merged_walls(spec.walls)
        walls_total += len(spec.walls)
        merged_total += len(merged)
        same = dataclasses.replace(spec, walls=tuple(merged))
        # Footprints agree cell by cell on a 2 cm grid (radius 0: the solids themselves)...
        assert np.array_equal(occupancy(spec, 0.02, 0.0).free, occupancy(same, 0.02, 0.0).free)
        # ...and so do the exact distances from random points.
        rng = np.random.default_rng(seed)
        x0, y0, x1, y1 = spec.bounds()
        for x, y in zip(rng.uniform(x0, x1, 20), rng.uniform(y0, y1, 20), strict=True):
            assert clearance(spec, x, y) == pytest.approx(clearance(same, x, y), abs=1e-12)
    assert merged_total < 0.8 * walls_total
