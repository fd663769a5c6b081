"""The OpenBot MJCF model: openbot.xml (the robot), scene.xml (the robot on a floor), README.md.

openbot.xml is the one source of the robot's body numbers. `BODY` holds the ones that code needs
outside MuJoCo (the wheels for odometry, the camera for geometry on images, the footprint for
planning), read from openbot.xml with ElementTree when this module is imported (~0.3 ms). This
module imports nothing but the standard library, so that code without MuJoCo can read the body
(sim/__init__.py, which Python runs first, does import MuJoCo today).

Lengths in metres, angles in radians (fovy in degrees, as MJCF writes it), mass in kilograms;
positions in the base body's frame: x forward, y left, z up, origin on the floor below the
wheel axle's midpoint.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).parent
OPENBOT_XML = HERE / "openbot.xml"
SCENE_XML = HERE / "scene.xml"

Vec3 = tuple[float, float, float]

#: MJCF attributes that turn a frame; the parser adds positions only, so it refuses these where
#: it would have to compose them.
_ORIENTATIONS = ("quat", "axisangle", "euler", "xyaxes", "zaxis")


@dataclass(frozen=True)
class OpenBotModel:
    """The body numbers of openbot.xml (SI units, base frame; see the module's docstring)."""

    wheel_radius: float  # of the wheels' collision spheres: the radius they roll on
    track: float  # between the left and right wheel centres (the wheel bodies' y)
    chassis_center: Vec3  # of the chassis collision box, which covers the whole footprint, wheels included
    chassis_half_size: Vec3
    camera_pos: Vec3  # the phone camera "phone"
    camera_pitch: float  # of its optical axis above the horizontal (0 = level)
    camera_fovy_deg: float  # nominal vertical field of view; sim/world.py sets the intrinsics per env
    sonar_range: float  # the rangefinder's cutoff: farther echoes read as none
    mass: float  # of the whole robot

    @property
    def camera_height(self) -> float:
        """The camera's optical centre above the floor."""
        return self.camera_pos[2]

    @property
    def camera_ahead(self) -> float:
        """The camera's optical centre ahead of the axle midpoint."""
        return self.camera_pos[0]

    @property
    def footprint(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the chassis collision box seen from above."""
        (cx, cy, _), (hx, hy, _) = self.chassis_center, self.chassis_half_size
        return cx - hx, cx + hx, cy - hy, cy + hy

    @property
    def footprint_radius(self) -> float:
        """Radius of the circle the footprint sweeps when the robot turns on the spot (its
        farthest corner from the axle midpoint)."""
        x0, x1, y0, y1 = self.footprint
        return math.hypot(max(-x0, x1), max(-y0, y1))


def _floats(text: str) -> tuple[float, ...]:
    # float() reads a decimal exactly as MuJoCo's parser (strtod) does: the same doubles.
    return tuple(float(v) for v in text.split())


def _default_chains(root: ET.Element) -> dict[str, list[ET.Element]]:
    """Each default class's <default> elements, the outermost first (MJCF inherits downwards)."""
    chains: dict[str, list[ET.Element]] = {}

    def walk(d: ET.Element, outer: list[ET.Element]) -> None:
        chain = [*outer, d]
        chains[d.get("class", "main")] = chain
        for inner in d.findall("default"):
            walk(inner, chain)

    for top in root.findall("default"):
        walk(top, [])
    return chains


@dataclass(frozen=True)
class _Element:
    attrs: dict[str, str]  # the element's own attributes over its default class's
    frame: Vec3  # position of the element's body in the base frame


def _base(root: ET.Element, name: str = "base") -> ET.Element:
    for b in root.iter("body"):
        if b.get("name") == name:
            return b
    raise ValueError(f"MJCF: no body named {name!r}")


def _elements(root: ET.Element) -> dict[tuple[str, str], _Element]:
    """Every named element inside the base body, by (tag, name): MJCF names are unique per kind
    only ("left_wheel" is a body, a joint and a geom)."""
    chains = _default_chains(root)
    out: dict[tuple[str, str], _Element] = {}

    def resolved(e: ET.Element, cls: str) -> dict[str, str]:
        attrs: dict[str, str] = {}
        for d in chains.get(e.get("class", cls), []):
            default = d.find(e.tag)
            if default is not None:
                attrs.update(default.attrib)
        attrs.update(e.attrib)
        return attrs

    def walk(body: ET.Element, cls: str, frame: Vec3) -> None:
        cls = body.get("childclass", cls)
        for e in body:
            if e.tag == "body":
                turned = [a for a in _ORIENTATIONS if a in e.attrib]
                if turned:
                    raise ValueError(f"MJCF: body {e.get('name')} is turned ({turned}); "
                                     "the parser adds positions only")
                # Bodies have no defaults; a body's pos is in its parent's frame, as an element's.
                child = _Element(dict(e.attrib), frame)
                if "name" in e.attrib:
                    out["body", e.attrib["name"]] = child
                walk(e, cls, _pos(child))
            elif "name" in e.attrib:
                out[e.tag, e.attrib["name"]] = _Element(resolved(e, cls), frame)

    # The base's own pos is where it starts in the world, no part of the body's shape.
    walk(_base(root), "main", (0.0, 0.0, 0.0))
    return out


def _pos(e: _Element) -> Vec3:
    x, y, z = _floats(e.attrs.get("pos", "0 0 0"))
    return e.frame[0] + x, e.frame[1] + y, e.frame[2] + z


def _pitch(camera: _Element) -> float:
    """Elevation of a camera's optical axis (its -z) from its xyaxes."""
    turned = [a for a in _ORIENTATIONS if a in camera.attrs and a != "xyaxes"]
    if turned or "xyaxes" not in camera.attrs:
        raise ValueError(f"MJCF: give the camera's orientation as xyaxes (it has {turned or 'none'})")
    x0, x1, x2, y0, y1, y2 = _floats(camera.attrs["xyaxes"])
    # z = x cross y; the camera looks along -z.
    look = (x2 * y1 - x1 * y2, x0 * y2 - x2 * y0, x1 * y0 - x0 * y1)
    # + 0.0: a level camera's atan2 gives -0.0, which reads as a tilt where there is none.
    return math.atan2(look[2], math.hypot(look[0], look[1])) + 0.0


def load(path: Path = OPENBOT_XML) -> OpenBotModel:
    """The body numbers of an OpenBot MJCF (openbot.xml unless told otherwise)."""
    root = ET.parse(path).getroot()
    el = _elements(root)
    left, right = el["body", "left_wheel"], el["body", "right_wheel"]
    chassis = el["geom", "chassis"]
    camera = el["camera", "phone"]
    sonar = root.find("sensor/rangefinder[@name='sonar']")
    if sonar is None:
        raise ValueError(f"{path.name}: no rangefinder named 'sonar'")
    cx, cy, cz = _pos(chassis)
    hx, hy, hz = _floats(chassis.attrs["size"])
    return OpenBotModel(
        wheel_radius=_floats(el["geom", "left_wheel"].attrs["size"])[0],
        track=_pos(left)[1] - _pos(right)[1],
        chassis_center=(cx, cy, cz),
        chassis_half_size=(hx, hy, hz),
        camera_pos=_pos(camera),
        camera_pitch=_pitch(camera),
        camera_fovy_deg=float(camera.attrs["fovy"]),
        sonar_range=float(sonar.attrib["cutoff"]),
        # Geoms add no mass (the robot's default class gives them density 0): the inertials do.
        mass=math.fsum(float(i.attrib["mass"]) for i in _base(root).iter("inertial")),
    )


BODY = load()
"""The OpenBot's body numbers, from openbot.xml."""

__all__ = ["BODY", "OPENBOT_XML", "SCENE_XML", "OpenBotModel", "load"]
