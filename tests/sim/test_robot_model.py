"""sim/robot/openbot/: the body numbers read from openbot.xml are today's constants, MuJoCo's
compiled model agrees with them, and the code that used to copy them reads them."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import mujoco
import numpy as np
import pytest

import contracts.policy.geometry
import sim.env
import sim.world
from sim.camera import CameraIntrinsics
from sim.envspec import ROBOT_RADIUS
from sim.robot.openbot import BODY, OPENBOT_XML, SCENE_XML, OpenBotModel, load
from sim.robot.openbot.render import View

#: The numbers as the code spelled them before it read openbot.xml (sim/env.py, sim/world.py,
#: contracts/policy/geometry.py, robots/sim/adapters.py): the parsed values must be these very floats.
TODAY = OpenBotModel(
    wheel_radius=0.033,
    track=0.145,
    chassis_center=(-0.02, 0.0, 0.045),
    chassis_half_size=(0.125, 0.085, 0.025),
    camera_pos=(0.105, 0.0, 0.1),
    camera_pitch=0.0,
    camera_fovy_deg=50.0,
    sonar_range=3.0,
    mass=0.7,
)


def test_parsed_numbers_are_todays_constants():
    assert BODY == TODAY
    assert (BODY.camera_height, BODY.camera_ahead) == (0.1, 0.105)
    assert BODY.footprint == (-0.145, 0.105, -0.085, 0.085)
    assert BODY.footprint_radius == math.hypot(0.145, 0.085)


def test_former_copies_read_the_model():
    assert (sim.env.WHEEL_RADIUS, sim.env.WHEEL_TRACK, sim.env.SONAR_RANGE) == (0.033, 0.145, 3.0)
    body = contracts.policy.geometry.Body()
    assert (body.wheel_radius_m, body.track_m) == (0.033, 0.145)
    assert body == contracts.policy.geometry.OPENBOT
    # The low-obstacle threshold as world.py computed it: 0.1 + 0.01, which is the float 0.11.
    assert sim.world.LOW_HEIGHT == 0.1 + sim.world.LOW_MARGIN == 0.11


def test_world_camera_height(make_room):
    world = sim.world.build(make_room((0.0, 0.0, 0.0), (1.0, 0.0)))
    assert world.camera_height == 0.1
    assert world.model.cam_pos[world.camera].tolist() == list(BODY.camera_pos)


def test_copies_that_stay_literals_agree():
    # The default focal length is from_fovy(fovy) rounded (sim/camera.py).
    assert CameraIntrinsics().fy == pytest.approx(CameraIntrinsics.from_fovy(BODY.camera_fovy_deg).fy, abs=0.005)
    # The planner's robot disc (sim/envspec.py) covers the footprint as it turns on the spot.
    assert BODY.footprint_radius <= ROBOT_RADIUS < BODY.footprint_radius + 0.01


@pytest.mark.parametrize("path", [OPENBOT_XML, SCENE_XML])
def test_mujoco_compiles_the_same_numbers(path: Path):
    m = mujoco.MjModel.from_xml_path(str(path))
    for side in ("left_wheel", "right_wheel"):
        assert m.geom(side).size[0] == BODY.wheel_radius  # the collision sphere
        assert m.geom(f"{side}_visual").size[0] == BODY.wheel_radius  # the cylinder drawn
        # The axle at the wheel radius above the floor: the wheels touch it with the base at z = 0.
        assert m.body(side).pos[2] == BODY.wheel_radius
    assert m.body("left_wheel").pos[1] - m.body("right_wheel").pos[1] == BODY.track
    assert m.body("left_wheel").pos[1] == -m.body("right_wheel").pos[1]
    assert m.geom("chassis").pos.tolist() == list(BODY.chassis_center)
    assert m.geom("chassis").size.tolist() == list(BODY.chassis_half_size)
    cam = m.camera("phone")
    assert cam.pos.tolist() == list(BODY.camera_pos)
    assert m.site("camera").pos.tolist() == list(BODY.camera_pos)
    assert float(cam.fovy[0]) == BODY.camera_fovy_deg
    look = -cam.mat0.reshape(3, 3)[:, 2]  # a MuJoCo camera looks along its -z
    assert math.atan2(look[2], math.hypot(look[0], look[1])) == pytest.approx(BODY.camera_pitch, abs=1e-12)
    np.testing.assert_allclose(look, (1.0, 0.0, 0.0), atol=1e-12)  # straight ahead
    assert float(m.sensor("sonar").cutoff[0]) == BODY.sonar_range
    assert m.body_subtreemass[m.body("base").id] == pytest.approx(BODY.mass, abs=1e-12)


def _edited(xml: str, *edits: tuple[str, str]) -> str:
    for old, new in edits:
        assert xml.count(old) == 1, old
        xml = xml.replace(old, new)
    return xml


def test_the_parser_follows_the_mjcf(tmp_path: Path):
    """A changed MJCF changes the numbers (the wheel radius comes through a default class)."""
    xml = OPENBOT_XML.read_text()
    path = tmp_path / "openbot.xml"
    path.write_text(_edited(
        xml,
        ('type="sphere" size="0.033"', 'type="sphere" size="0.04"'),
        ('pos="0 0.0725 0.033"', 'pos="0 0.08 0.04"'),
        ('pos="0 -0.0725 0.033"', 'pos="0 -0.08 0.04"'),
        ('fovy="50"', 'fovy="60"'),
        # The camera's up axis leans back by 30 degrees: it looks 30 degrees down.
        ('xyaxes="0 -1 0 0 0 1"', 'xyaxes="0 -1 0 0.5 0 0.8660254037844386"'),
    ))
    body = load(path)
    assert (body.wheel_radius, body.track, body.camera_fovy_deg) == (0.04, 0.16, 60.0)
    assert body.camera_pitch == pytest.approx(-math.radians(30))
    m = mujoco.MjModel.from_xml_path(str(path))
    look = -m.camera("phone").mat0.reshape(3, 3)[:, 2]
    assert math.atan2(look[2], math.hypot(look[0], look[1])) == pytest.approx(body.camera_pitch)
    path.write_text(_edited(xml, ('xyaxes="0 -1 0 0 0 1"', 'euler="0 0 0"')))
    with pytest.raises(ValueError, match="xyaxes"):
        load(path)


def test_loads_without_mujoco():
    """The model's module alone (the `sim` package's __init__ imports MuJoCo, so load the file by
    itself) needs neither MuJoCo nor torch nor numpy."""
    init = Path(sys.modules[OpenBotModel.__module__].__file__)
    code = (
        "import importlib.util, sys\n"
        "for name in ('mujoco', 'torch', 'numpy'):\n"
        "    sys.modules[name] = None  # importing it now fails\n"
        f"spec = importlib.util.spec_from_file_location('openbot_alone', {str(init)!r})\n"
        "mod = sys.modules['openbot_alone'] = importlib.util.module_from_spec(spec)\n"
        "spec.loader.exec_module(mod)\n"
        "print(mod.BODY.wheel_radius, mod.BODY.track, mod.BODY.camera_height)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.split() == ["0.033", "0.145", "0.1"]


def test_the_readme_picture_renders(tmp_path: Path):
    # In a process of its own: a mujoco.Renderer's EGL context, once freed, crashed the next
    # sim.render.CameraRenderer made in the same process (tests/robots/test_sim_depth.py after this).
    out = tmp_path / "openbot.png"
    subprocess.run([sys.executable, "-m", "sim.robot.openbot.render", "--out", str(out)], check=True, timeout=120,
                   capture_output=True)
    img = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB)
    assert img.shape == (View().height, View().width, 3) and img.dtype == np.uint8
    r, g, b = (img[..., k].astype(int) for k in range(3))
    orange = (r > 120) & (r > 1.3 * g) & (b < 0.3 * r)  # the chassis, lit and in shade
    assert 0.02 < orange.mean() < 0.5
