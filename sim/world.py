"""Compose the MuJoCo model of one world: the OpenBot MJCF plus a procedural room (mjSpec).

Geom groups: 0 = floor, walls and obstacles at least as tall as the camera; 1 = obstacles lower
than the camera (the camera sees floor beyond them; `World.has_low_obstacles` says whether a world
has any); 2, 3 = the robot (never seen by its own camera or rays).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.camera import CameraIntrinsics
from sim.envspec import EnvSpec, Shape
from sim.robot.openbot import BODY, OPENBOT_XML

#: Collision bits, as in openbot.xml: 1 floor, 2 obstacles and walls.
FLOOR_BITS, OBSTACLE_BITS = 1, 2
GROUP_TALL, GROUP_LOW = 0, 1
#: Rays and camera renders see these groups (world only).
WORLD_GROUPS = np.array([1, 1, 0, 0, 0, 0], dtype=np.uint8)
#: Margin (m) under which an obstacle counts as low: the camera sits a little lower than its
#: nominal height (openbot.xml's) on soft contacts.
LOW_MARGIN = 0.01
#: Obstacles lower than this (m) are low: the camera sees floor beyond them.
LOW_HEIGHT = BODY.camera_height + LOW_MARGIN

STAT_EXTENT = 20.0  # m

FLOOR_RGBA = (0.76, 0.72, 0.66, 1.0)
WALL_RGBA = (0.93, 0.93, 0.9, 1.0)


@dataclass(frozen=True)
class Physics:
    """Physics settings. 0.02 s steps are as coarse as the contacts stay stable (their time
    constant is 2 steps); 5 substeps make one 10 Hz control step."""

    timestep: float = 0.02
    substeps: int = 5


@functools.cache
def _robot_spec() -> mujoco.MjSpec:
    """The parsed robot; each world starts from a copy (0.03 ms, parsing takes 0.35 ms)."""
    return mujoco.MjSpec.from_string(OPENBOT_XML.read_text())


@dataclass
class World:
    """A compiled world and the indices that the sensors and the env read every step."""

    spec: EnvSpec
    model: mujoco.MjModel
    data: mujoco.MjData
    intrinsics: CameraIntrinsics
    floor_geom: int
    camera: int
    base_body: int
    sensor: dict[str, slice]
    wheel_qpos: np.ndarray  # indices of the left and right wheel angles in qpos
    has_low_obstacles: bool
    camera_height: float  # nominal (m)

    def reset(self) -> None:
        """Robot back at the start, at rest, settled on its contacts."""
        mujoco.mj_resetData(self.model, self.data)
        x, y, yaw = self.spec.start
        self.data.qpos[0:4] = (x, y, 0.0, yaw)
        mujoco.mj_forward(self.model, self.data)

    def read(self, name: str) -> np.ndarray:
        return self.data.sensordata[self.sensor[name]]


def _add_box(body: mujoco.MjsBody, s, group: int, rgba) -> None:
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX if s.kind == "box" else mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[s.half_x, s.half_y, s.height / 2] if s.kind == "box" else [s.half_x, s.height / 2, 0],
        pos=[s.x, s.y, s.height / 2],
        quat=[np.cos(s.yaw / 2), 0, 0, np.sin(s.yaw / 2)],
        contype=OBSTACLE_BITS,
        conaffinity=0,
        group=group,
        rgba=list(rgba),
    )


def merged_walls(walls: tuple[Shape, ...]) -> list[Shape]:
    """The same solid with fewer boxes: axis-aligned boxes that share their extent across one
    axis and overlap or touch along the other become one (a world's side walls are one box per
    room side, ~12 per world, ~8 merged). Every ray cast costs ~0.25 us per geom of set-up and
    each ray ~10 ns per geom, so this cuts the per-step ray cost by about a sixth."""
    out = [w for w in walls if w.kind != "box" or w.yaw != 0.0]
    boxes = [w for w in walls if w.kind == "box" and w.yaw == 0.0]
    for along_x in (True, False):
        groups: dict[tuple[float, float, float], list[Shape]] = {}
        for b in boxes:
            key = (b.y, b.half_y, b.height) if along_x else (b.x, b.half_x, b.height)
            groups.setdefault(key, []).append(b)
        boxes = []
        for (c, half, height), members in groups.items():
            spans = sorted(
                (b.x - b.half_x, b.x + b.half_x) if along_x else (b.y - b.half_y, b.y + b.half_y) for b in members
            )
            merged = [list(spans[0])]
            for lo, hi in spans[1:]:
                if lo <= merged[-1][1]:
                    merged[-1][1] = max(merged[-1][1], hi)
                else:
                    merged.append([lo, hi])
            for lo, hi in merged:
                mid, half_len = (lo + hi) / 2, (hi - lo) / 2
                if along_x:
                    boxes.append(Shape("box", mid, c, half_len, half, height))
                else:
                    boxes.append(Shape("box", c, mid, half, half_len, height))
    return boxes + out


def build(spec: EnvSpec, intrinsics: CameraIntrinsics | None = None, physics: Physics | None = None) -> World:
    cam = intrinsics or CameraIntrinsics()
    phys = physics or Physics()
    ms = _robot_spec().copy()
    ms.modelname = f"proceduralsim_{spec.seed}"
    ms.option.timestep = phys.timestep
    ms.visual.global_.offwidth = cam.width
    ms.visual.global_.offheight = cam.height
    # No multisampling: segmentation and depth must be exact per pixel.
    ms.visual.quality.offsamples = 0
    # One extent for every world: the shared render context (sim/render.py) bakes in values
    # scaled by it, and a context built for another extent draws near objects a pixel or two off.
    ms.stat.extent = STAT_EXTENT
    ms.visual.headlight.ambient = [0.35, 0.35, 0.35]
    ms.visual.headlight.diffuse = [0.5, 0.5, 0.5]

    c = ms.camera("phone")
    c.resolution = [cam.width, cam.height]
    # With the sensor size equal to the resolution, lengths on the sensor are pixels.
    c.sensor_size = [cam.width, cam.height]
    c.focal_length = [cam.fx, cam.fy]
    c.principal_length = list(cam.mujoco_principal())

    wb = ms.worldbody
    x0, y0, x1, y1 = spec.bounds()
    wb.add_light(pos=[(x0 + x1) / 2, (y0 + y1) / 2, 4.0], dir=[0.3, 0.2, -1.0], castshadow=False)
    wb.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[(x0 + x1) / 2, (y0 + y1) / 2, 0],
        size=[(x1 - x0) / 2 + 1.0, (y1 - y0) / 2 + 1.0, 0.05],
        contype=FLOOR_BITS,
        conaffinity=0,
        solref=[0.04, 1],
        group=GROUP_TALL,
        rgba=list(FLOOR_RGBA),
    )
    for w in merged_walls(spec.walls):
        _add_box(wb, w, GROUP_TALL, WALL_RGBA)
    low = False
    for k, o in enumerate(spec.obstacles):
        is_low = o.height < LOW_HEIGHT
        low |= is_low
        rgba = (*spec.colors[k], 1.0) if k < len(spec.colors) else (0.5, 0.5, 0.5, 1.0)
        _add_box(wb, o, GROUP_LOW if is_low else GROUP_TALL, rgba)

    try:
        model = ms.compile()
    except ValueError as e:
        raise ValueError(f"world of seed {spec.seed} does not compile: {e}") from e
    # Near clipping plane at 5 mm: the default (1% of the model's extent, often > 0.1 m) would
    # cut away a wall right in front of the camera.
    model.vis.map.znear = 0.005 / model.stat.extent
    data = mujoco.MjData(model)
    sensor = {}
    for i in range(model.nsensor):
        adr, dim = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        sensor[model.sensor(i).name] = slice(adr, adr + dim)
    wheels = np.array(
        [model.jnt_qposadr[model.joint(n).id] for n in ("left_wheel", "right_wheel")], dtype=np.intp
    )
    world = World(
        spec=spec,
        model=model,
        data=data,
        intrinsics=cam,
        floor_geom=model.geom("floor").id,
        camera=model.camera("phone").id,
        base_body=model.body("base").id,
        sensor=sensor,
        wheel_qpos=wheels,
        has_low_obstacles=low,
        camera_height=BODY.camera_height,
    )
    world.reset()
    return world
