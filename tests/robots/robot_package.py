"""Run by the Python of a robot-only install (tests/robots/test_robot_package.py), not by pytest: what a
robot computer with `pip install openbot-fleet` (no `[site]`) can import and drive.

    python -I robot_package.py check          # the robot's modules import, the site's packages are absent
    python -I robot_package.py drive PORT     # the serial link and body drive a robot, odometry moves

Each prints one JSON line with what it found; an assertion that fails exits non-zero. Run it with `-I`
and outside the checkout, so that the modules come from the install and not from the working tree.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import pkgutil
import sys
import time
from typing import Any

import numpy as np

from contracts.policy.waypoints import WaypointConfig, Waypoints
from robots.app.ekf import PoseEKF
from robots.real.body import SerialBody
from robots.real.serial_link import SerialLink

#: what the site has and the robot must not (pyproject's `site` extra)
SITE_PACKAGES = ("torch", "mujoco", "gymnasium")
#: the robot's side: every module of these packages imports on the robot
ROBOT_PACKAGES = ("bus", "contracts", "robots.real", "robots.app")
#: the modules of those packages that belong to the site, and the site package each needs
SITE_ONLY = {
    "bus.onnx_export": "torch",  # the learner's and perception's ONNX exporter
    "contracts.policy.worlds": "gymnasium",  # the fleet's worlds are sim.env's configurations (MuJoCo)
}


def robot_modules() -> list[str]:
    names = []
    for pkg in ROBOT_PACKAGES:
        names.append(pkg)
        path = importlib.import_module(pkg).__path__
        names += [m.name for m in pkgutil.walk_packages(path, pkg + ".") if not m.name.endswith(".__main__")]
    return sorted(names)


def check() -> dict[str, Any]:
    present = [p for p in SITE_PACKAGES if importlib.util.find_spec(p) is not None]
    assert not present, f"the site's packages are installed: {present}"
    imported, site_only = [], {}
    for name in robot_modules():
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as e:
            # a robot module that needs a site package is a robot install that cannot run it
            assert SITE_ONLY.get(name) == e.name, f"{name} does not import on the robot: {e!r}"
            site_only[name] = e.name
            continue
        imported.append(name)
    assert site_only.keys() == SITE_ONLY.keys(), f"these now import without the site: {SITE_ONLY.keys() - site_only}"
    loaded = [p for p in SITE_PACKAGES if p in sys.modules]
    assert not loaded, f"importing the robot's modules loaded {loaded}"

    # The waypoint guide's planner is numba-compiled: compile and run it here, round a wall across
    # the way (tests/learner/test_waypoints.py has the geometry).
    w = Waypoints((0.0, 0.0), (4.0, 0.0), np.array([80]), config=WaypointConfig(look_m=3.0))
    i, j = w.cell(np.full(31, 2.0), np.linspace(-1.5, 1.5, 31))
    w.evidence[i, j] = 1
    waypoint = w.waypoint((0.0, 0.0, 0.0))
    assert abs(waypoint[1]) > 1.6, f"the guide did not go round the wall: {waypoint}"

    robots = importlib.import_module("robots")
    return {"python": sys.version.split()[0], "robots": robots.__file__, "imported": len(imported),
            "site_only": site_only, "waypoint": [float(v) for v in waypoint]}


def drive(port: str, seconds: float = 2.0) -> dict[str, Any]:
    """Connect, read the features, drive ahead at 0.6 for `seconds` at 10 Hz with the wheel-odometry EKF
    (as the adapter does with `--pose none`), stop."""
    link = SerialLink(port).start()
    try:
        assert link.wait_connected(10), "the robot did not answer"
        st = link.state()
        assert st.features is not None and st.features.body == "RTR_TT", st.features
        body, ekf = SerialBody(link), PoseEKF()
        ekf.reset()
        deadline = time.monotonic() + 5
        while link.state().ticks is None:
            assert time.monotonic() < deadline, "no tick report"
            time.sleep(0.05)
        t0 = link.state().ticks
        assert t0 is not None
        max_rpm = 0.0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            body.drive(0.6, 0.6)
            reading = body.read()
            ekf.step(0.1, reading.wheel_speeds)
            if reading.rpm:
                max_rpm = max(max_rpm, *reading.rpm)
            time.sleep(0.1)
        body.drive(0.0, 0.0)
        t1 = link.state().ticks
        assert t1 is not None
        est = ekf.estimate()
        ticks = (t1.left - t0.left, t1.right - t0.right)
        assert min(ticks) > 20 and max_rpm > 100, (ticks, max_rpm)
        assert 0.3 < est.x < 3.0 and abs(est.y) < 0.2, est
        return {"python": sys.version.split()[0], "body": st.features.body, "ticks": ticks, "max_rpm": max_rpm,
                "x_m": est.x, "y_m": est.y}
    finally:
        link.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("check")
    d = sub.add_parser("drive")
    d.add_argument("port")
    args = ap.parse_args()
    print(json.dumps(check() if args.what == "check" else drive(args.port)))


if __name__ == "__main__":
    main()
