"""Rendering on demand: the robot's RGB, depth and floor segmentation, and a top view.

Headless through EGL (set MUJOCO_GL=egl before mujoco is imported). One GL context serves every
world (creating one takes ~100 ms); the render context is rebuilt (~40 ms) the first time a new
world is drawn, so a reset costs nothing unless the episode renders.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from sim.envspec import EnvSpec
from sim.world import LOW_HEIGHT, WORLD_GROUPS, World


@dataclass(frozen=True)
class Frames:
    rgb: np.ndarray  # (h, w, 3) uint8
    depth: np.ndarray  # (h, w) float32, metres along the optical axis
    floor: np.ndarray  # (h, w) uint8, 1 = floor (ground truth segmentation)


class CameraRenderer:
    """Renders the phone camera of whatever world it is given."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = width, height
        # Mesa's llvmpipe and Triton (which PyTorch's wheels bring, imported by its optimisers)
        # each carry an LLVM: Triton loaded after an EGL context segfaults, loaded before it is fine.
        with contextlib.suppress(ImportError):
            import triton  # noqa: F401
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._ctx: mujoco.MjrContext | None = None
        self._scene: mujoco.MjvScene | None = None
        self._model: mujoco.MjModel | None = None
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = WORLD_GROUPS
        # The rangefinder (sonar) would be drawn as a ray in front of the camera.
        self._opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 0
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._depth = np.empty((height, width), dtype=np.float32)

    def _bind(self, world: World) -> None:
        m = world.model
        if m is self._model:
            return
        if (m.vis.global_.offwidth, m.vis.global_.offheight) != (self.width, self.height):
            raise ValueError(
                f"world renders at {m.vis.global_.offwidth}x{m.vis.global_.offheight}, "
                f"this renderer at {self.width}x{self.height}; make one renderer per size"
            )
        self._gl.make_current()
        # A render context built for another world draws near objects a pixel or two off (it
        # keeps model-dependent state), so each world gets its own; the GL context is kept.
        if self._ctx is not None:
            self._ctx.free()
        self._ctx = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_50.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(m, maxgeom=m.ngeom + 50)
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
        ):
            self._scene.flags[flag] = 0
        self._model = m

    def _draw(self, world: World, segment: bool) -> None:
        self._bind(world)
        assert self._scene is not None and self._ctx is not None
        self._gl.make_current()
        self._cam.fixedcamid = world.camera
        mujoco.mjv_updateScene(
            world.model, world.data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        mujoco.mjr_render(self._rect, self._scene, self._ctx)

    def rgb(self, world: World) -> np.ndarray:
        self._draw(world, segment=False)
        assert self._ctx is not None
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        return np.flipud(self._rgb).copy()

    def depth_floor(self, world: World) -> tuple[np.ndarray, np.ndarray]:
        """Depth (m along the optical axis) and the floor mask, from one segmentation pass (flat
        colours also give the more accurate depth at range)."""
        self._draw(world, segment=True)
        assert self._ctx is not None and self._scene is not None
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._ctx)
        seg = np.flipud(self._rgb).astype(np.int32)
        # IDCOLOR writes segid + 1 into the 24 colour bits (0 = background).
        segid = seg[..., 0] + seg[..., 1] * 256 + seg[..., 2] * 65536 - 1
        floor_ids = [
            g.segid
            for g in self._scene.geoms[: self._scene.ngeom]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid == world.floor_geom
        ]
        floor = np.isin(segid, floor_ids).astype(np.uint8)
        # Reversed-Z depth buffer (MuJoCo's default): undo the perspective projection.
        extent = world.model.stat.extent
        near = np.float32(world.model.vis.map.znear * extent)
        far = np.float32(world.model.vis.map.zfar * extent)
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        depth = (d / (np.flipud(self._depth).astype(np.float64) + c)).astype(np.float32)
        return depth, floor

    def frames(self, world: World) -> Frames:
        depth, floor = self.depth_floor(world)
        return Frames(self.rgb(world), depth, floor)

    def close(self) -> None:
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None
        self._gl.free()


def mask_boundary(mask: np.ndarray) -> np.ndarray:
    """Uppermost floor row per column of a floor mask (mask height where there is none)."""
    any_floor = mask.any(axis=0)
    return np.where(any_floor, mask.argmax(axis=0), mask.shape[0])


def top_view(
    spec: EnvSpec,
    path: list[tuple[float, float]] | None = None,
    trajectory: np.ndarray | None = None,
    out: Path | None = None,
):
    """The world from above: walls, obstacles (low ones hatched), start, goal, path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as mp
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    for room in spec.rooms:
        ax.add_patch(mp.Rectangle((room.x0, room.y0), room.x1 - room.x0, room.y1 - room.y0, color="#efe9df"))
    for k, s in enumerate(spec.solids):
        is_wall = k < len(spec.walls)
        color = "#555555" if is_wall else spec.colors[k - len(spec.walls)] if spec.colors else "#888888"
        hatch = "///" if not is_wall and s.height < LOW_HEIGHT else None
        if s.kind == "cylinder":
            patch = mp.Circle((s.x, s.y), s.half_x, facecolor=color, hatch=hatch)
        else:
            c, sn = math.cos(s.yaw), math.sin(s.yaw)
            corner = (s.x - c * s.half_x + sn * s.half_y, s.y - sn * s.half_x - c * s.half_y)
            patch = mp.Rectangle(
                corner, 2 * s.half_x, 2 * s.half_y, angle=math.degrees(s.yaw), facecolor=color, hatch=hatch
            )
        ax.add_patch(patch)
    if path:
        p = np.asarray(path)
        ax.plot(p[:, 0], p[:, 1], "--", color="tab:blue", lw=1.5, label="feasible path")
    if trajectory is not None and len(trajectory):
        ax.plot(trajectory[:, 0], trajectory[:, 1], "-", color="tab:orange", lw=1.5, label="driven")
    sx, sy, syaw = spec.start
    ax.plot(sx, sy, "o", color="tab:green", ms=9, label="start")
    ax.arrow(sx, sy, 0.4 * math.cos(syaw), 0.4 * math.sin(syaw), width=0.03, color="tab:green")
    ax.plot(*spec.goal, "*", color="tab:red", ms=14, label="goal")
    x0, y0, x1, y1 = spec.bounds()
    ax.set_xlim(x0 - 0.3, x1 + 0.3)
    ax.set_ylim(y0 - 0.3, y1 + 0.3)
    ax.set_aspect("equal")
    ax.set_title(f"ProceduralSim seed {spec.seed}: {len(spec.rooms)} rooms, {len(spec.obstacles)} obstacles")
    ax.legend(loc="best", fontsize=8, framealpha=0.6)
    if out is not None:
        fig.savefig(out, dpi=100, bbox_inches="tight")
        plt.close(fig)
    return fig
