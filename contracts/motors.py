"""How the fleet's motors are judged from the wheel gain ratios (left / right) the learner measures in
each accepted recording (services.learner.calibration): the one rule the learner's wheel scale and the
dashboard's motor check both follow."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

MIN_EPISODES = 10  # episodes that measured the motors before the fleet's ratio is used
# A robot whose ratio is this far (relative) from the fleet's has a motor unlike its build's (worn,
# blocked, a loose wire): the fleet's one wheel scale does not fit it. Said once it measured
# MIN_ROBOT_EPISODES episodes (fewer say too little).
OFF_FLEET = 0.1
MIN_ROBOT_EPISODES = 5


def fleet_ratio(ratios: Sequence[float], at_least: int = 1) -> float | None:
    """The fleet's left / right ratio: the median of its episodes', once there are `at_least` of them."""
    return float(np.median(ratios)) if ratios and len(ratios) >= at_least else None


def against_fleet(ratio: float | None, measured: int, fleet: float | None) -> tuple[float | None, bool]:
    """A robot's ratio (the median of its `measured` episodes') relative to the fleet's: how far off it
    is (ratio / fleet - 1; None without both), and whether its motors want checking."""
    off = None if ratio is None or fleet is None else ratio / fleet - 1
    return off, off is not None and measured >= MIN_ROBOT_EPISODES and abs(off) > OFF_FLEET


def motors(by_robot: Mapping[str, Sequence[float]], at_least: int) -> tuple[float | None, dict[str, dict[str, Any]]]:
    """The fleet's ratio (`fleet_ratio` of every robot's, once `at_least`), and per robot, by name:
    `measured` (its ratios), `ratio` (their median), `off` and `check` (`against_fleet`)."""
    fleet = fleet_ratio([r for rs in by_robot.values() for r in rs], at_least)
    robots = {}
    for robot, ratios in sorted(by_robot.items()):
        own = fleet_ratio(ratios)
        off, check = against_fleet(own, len(ratios), fleet)
        robots[robot] = {"measured": len(ratios), "ratio": own, "off": off, "check": check}
    return fleet, robots
