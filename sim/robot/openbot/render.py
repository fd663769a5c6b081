"""Render the README's picture of the OpenBot (scene.xml), headless:

    MUJOCO_GL=egl python -m sim.robot.openbot.render [--out sim/robot/openbot/openbot.png]

A free camera looks at the robot from the front left and above; the phone camera's frustum
(yellow, its field of view at the sim's 160 x 90) shows where the robot looks. Floor squares are 0.1 m.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import cv2
import mujoco
import numpy as np

# Importing `sim` (which Python does first) has set MUJOCO_GL=egl unless the user chose otherwise.
from sim.camera import CameraIntrinsics
from sim.robot.openbot import HERE, SCENE_XML


@dataclass(frozen=True)
class View:
    """The free camera: MuJoCo's orbit around `lookat` (degrees, metres)."""

    lookat: tuple[float, float, float] = (0.03, 0.0, 0.04)  # a little ahead, so the frustum fits
    distance: float = 0.45
    azimuth: float = -140.0  # the view direction from +x, counter-clockwise: -140 sees the front left
    elevation: float = -28.0
    width: int = 960
    height: int = 640


def render(view: View | None = None, frustum: bool = True) -> np.ndarray:
    """The picture, (height, width, 3) uint8 RGB."""
    view = view or View()
    model = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    # The offscreen buffer must hold the picture; MuJoCo's default is 640 x 480.
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, view.width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, view.height)
    # MuJoCo draws a camera's frustum only when the camera has a resolution; the sim sets its
    # per env (sim/world.py), the MJCF leaves it at 1 x 1. Its glyph and frustum are scaled down
    # to the robot's size.
    cam_id = model.camera("phone").id
    intrinsics = CameraIntrinsics()
    model.cam_resolution[cam_id] = (intrinsics.width, intrinsics.height)
    model.vis.scale.camera, model.vis.scale.frustum = 0.1, 0.6
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = view.lookat
    cam.distance, cam.azimuth, cam.elevation = view.distance, view.azimuth, view.elevation
    opt = mujoco.MjvOption()
    opt.flags[mujoco.mjtVisFlag.mjVIS_CAMERA] = frustum
    with mujoco.Renderer(model, view.height, view.width) as r:
        r.update_scene(data, cam, opt)
        return r.render().copy()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=HERE / "openbot.png")
    p.add_argument("--no-frustum", action="store_true", help="leave out the phone camera's frustum")
    args = p.parse_args(argv)
    cv2.imwrite(str(args.out), cv2.cvtColor(render(frustum=not args.no_frustum), cv2.COLOR_RGB2BGR))
    print(args.out)


if __name__ == "__main__":
    main()
