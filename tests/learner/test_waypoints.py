"""Waypoints from the robot's own map: hits where the floor ends, a way round them, the goal
itself where nothing is in the way."""

import math

import numpy as np
import pytest

from contracts.policy.unicycle import UnicyclePolicy
from contracts.policy.waypoints import CAMERA_AHEAD_M, CAMERA_HEIGHT_M, WaypointConfig, Waypoints
from services.learner import evaluate as E
from sim.camera import CameraIntrinsics
from sim.envspec import split_seeds

CAM = CameraIntrinsics()
CENTRE = np.array([80])  # the image column through the optical axis (its centre is 0.5 px right of it)


def boundary_at(ahead_m: float) -> float:
    """The boundary value (row / image height) that the map takes for floor ending `ahead_m` in front
    of the camera."""
    return ((CAMERA_HEIGHT_M / ahead_m) * CAM.fy + CAM.cy - WaypointConfig().hit_row) / CAM.height


def hit_cells(w: Waypoints) -> list[tuple[float, float]]:
    i, j = np.nonzero(w.hits)
    return [(w.x0 + (b + 0.5) * w.cfg.cell_m, w.y0 + (a + 0.5) * w.cfg.cell_m) for a, b in zip(i, j, strict=True)]


@pytest.mark.parametrize(("yaw", "expected"),
                         [(0.0, (1.0 + CAMERA_AHEAD_M, 0.0)), (math.pi / 2, (0.0, 1.0 + CAMERA_AHEAD_M))])
def test_a_boundary_row_is_mapped_where_the_floor_ends(yaw: float, expected: tuple[float, float]) -> None:
    w = Waypoints((0.0, 0.0), (5.0, 0.0), CENTRE)
    w.observe((0.0, 0.0, yaw), np.array([boundary_at(1.0)]))
    (x, y), = hit_cells(w)
    assert math.dist((x, y), expected) < w.cfg.cell_m


def test_far_floor_is_not_mapped_and_no_floor_is_a_hit_in_front() -> None:
    w = Waypoints((0.0, 0.0), (5.0, 0.0), CENTRE)
    w.observe((0.0, 0.0, 0.0), np.array([0.5]))  # the horizon row: floor to ~19 m, beyond range_m
    assert not w.hits.any()
    w.observe((0.0, 0.0, 0.0), np.array([1.0]))  # no floor in view: something right in front
    (x, _), = hit_cells(w)
    assert CAMERA_AHEAD_M < x < CAMERA_AHEAD_M + 0.3


def test_with_nothing_in_the_way_the_waypoint_is_the_goal() -> None:
    w = Waypoints((0.0, 0.0), (4.0, 1.0), CENTRE)
    np.testing.assert_allclose(w.waypoint((0.0, 0.0, 0.0)), (4.0, 1.0))
    d, a = w.goal_features((0.0, 0.0, math.pi / 2), np.array([0.5]))
    assert d == pytest.approx(math.hypot(4, 1)) and a == pytest.approx(math.atan2(1, 4) - math.pi / 2, abs=1e-6)


def test_a_wall_seen_across_the_straight_line_sends_the_robot_round_its_end() -> None:
    w = Waypoints((0.0, 0.0), (4.0, 0.0), CENTRE, config=WaypointConfig(look_m=3.0))
    i, j = w.cell(np.full(31, 2.0), np.linspace(-1.5, 1.5, 31))  # a 3 m wall at x = 2, across the way
    w.evidence[i, j] = 1
    p = w.waypoint((0.0, 0.0, 0.0))
    assert abs(p[1]) > 1.5 + 0.1, "round an end of the wall, past its inflation"
    assert p[0] < 2.0 and math.dist(p, (0.0, 0.0)) <= 3.0 + 1e-9
    # once past the wall's end the goal is in sight again
    np.testing.assert_allclose(w.waypoint((3.0, 2.2, 0.0)), (4.0, 0.0))


def test_an_evaluation_with_waypoints_keeps_the_goals_metrics() -> None:
    policy = UnicyclePolicy()
    seeds = split_seeds("eval", 3)
    guided = E.summary(E.episodes(policy, policy.spec, seeds, waypoints=WaypointConfig()))
    assert guided["episodes"] == 3 and 0.0 <= guided["success_rate"] <= 1.0 and guided["goal_distance_m"] >= 0.0
    with pytest.raises(ValueError, match="floor boundary"):
        E.episodes(policy, type(policy.spec)("rays", 11), seeds[:1], waypoints=WaypointConfig())


def test_floor_seen_later_clears_a_hit_that_a_coarse_far_row_put_in_the_way() -> None:
    w = Waypoints((0.0, 0.0), (5.0, 0.0), CENTRE)
    w.observe((0.0, 0.0, 0.0), np.array([boundary_at(1.5)]))
    (x, _), = hit_cells(w)
    assert x == pytest.approx(1.5 + CAMERA_AHEAD_M, abs=w.cfg.cell_m)
    w.observe((0.0, 0.0, 0.0), np.array([boundary_at(2.5)]))  # floor seen past it: one sighting
    assert w.hits.any(), "a hit outweighs one sighting of floor"
    w.observe((0.0, 0.0, 0.0), np.array([boundary_at(2.5)]))
    assert [x for x, _ in hit_cells(w)] == [pytest.approx(2.5 + CAMERA_AHEAD_M, abs=0.2)]


def test_a_gap_that_the_wide_inflation_closes_is_taken_with_the_narrow_one() -> None:
    wide_only, both = (Waypoints((0.0, 0.0), (4.0, 0.0), CENTRE, config=WaypointConfig(inflate_m=inflate))
                       for inflate in ((0.2,), (0.2, 0.1)))
    for w in (wide_only, both):
        # a wall across the whole map at x = 2 (no way round its ends), with a 3-cell gap at y = 1:
        # 2 cells (0.2 m) of inflation on each side close it, 1 cell leaves it open
        (gap,), (col,) = w.cell(np.array([2.05]), np.array([1.0]))
        rows = np.array([i for i in range(w.n) if abs(i - gap) > 1])
        w.evidence[rows, col] = 1
    np.testing.assert_allclose(wide_only.waypoint((0.0, 0.0, 0.0)), (4.0, 0.0))  # no way known: the goal
    p = both.waypoint((0.0, 0.0, 0.0))
    assert 0.5 < p[1] < 1.5 and p[0] <= 2.2, f"toward the gap, got {p}"


def test_a_robot_stuck_off_its_way_turns_toward_it_then_the_policy_drives_again() -> None:
    cfg = WaypointConfig()
    w = Waypoints((0.0, 0.0), (0.0, 4.0), CENTRE, config=cfg)  # the goal 90 degrees to the left
    policy = np.array([0.0, 0.0], np.float32)  # a policy holding still
    for _ in range(cfg.stuck_frames):
        w.goal_features((0.0, 0.0, 0.0), np.array([0.5]))
        assert w.wheels(policy).tolist() == [0.0, 0.0]
    w.goal_features((0.0, 0.0, 0.0), np.array([0.5]))
    left, right = w.wheels(policy)
    assert left == -cfg.turn_speed and right == cfg.turn_speed, "a turn on the spot to the left"
    w.goal_features((0.0, 0.0, math.pi / 2), np.array([0.5]))  # facing the goal now
    assert w.wheels(policy).tolist() == [0.0, 0.0]
    assert WaypointConfig(unstick=False).unstick is False
    still = Waypoints((0.0, 0.0), (0.0, 4.0), CENTRE, config=WaypointConfig(unstick=False))
    for _ in range(2 * cfg.stuck_frames):
        still.goal_features((0.0, 0.0, 0.0), np.array([0.5]))
        assert still.wheels(policy).tolist() == [0.0, 0.0]


def test_a_stale_pose_maps_nothing_and_is_no_sign_of_being_stuck() -> None:
    cfg = WaypointConfig()
    w = Waypoints((0.0, 0.0), (0.0, 4.0), CENTRE, config=cfg)
    policy = np.array([0.0, 0.0], np.float32)
    for _ in range(3 * cfg.stuck_frames):  # tracking lost: the tracker holds its last pose
        w.goal_features((0.0, 0.0, 0.0), np.array([1.0]), tracking=False)
        assert w.wheels(policy).tolist() == [0.0, 0.0]
    assert not w.hits.any()


def test_sight_lines_skip_the_robots_surroundings_and_stop_at_blocked_cells() -> None:
    w = Waypoints((0.0, 0.0), (4.0, 0.0), CENTRE)
    rng = np.random.default_rng(0)
    for _ in range(20):
        w._blocked = rng.random(w.hits.shape) < 0.02  # the plan's inflated hits
        p = rng.uniform(-2.0, 2.0, 2)
        points = p + rng.uniform(-4.0, 4.0, (16, 2))
        # the rule, in numpy: samples every half cell along each segment, blocked ones beyond 0.25 m count
        d = points - p
        t = np.linspace(0.0, 1.0, 2 + math.ceil(2 * np.linalg.norm(d, axis=1).max() / w.cfg.cell_m))
        seg = p + d[:, None, :] * t[None, :, None]
        i, j = w.cell(seg[..., 0], seg[..., 1])
        near = np.linalg.norm(seg - p, axis=2) < 0.25
        np.testing.assert_array_equal(w._in_sight(p, points), (~w._blocked[i, j] | near).all(axis=1))
    w._blocked = np.zeros_like(w.hits)
    w._blocked[w.cell_of(np.array([0.1, 0.0]))] = True  # within 0.25 m of the robot: not in the way
    w._blocked[w.cell_of(np.array([1.0, 0.0]))] = True
    assert w._in_sight(np.zeros(2), np.array([[0.8, 0.0], [2.0, 0.0], [0.0, 2.0]])).tolist() == [True, False, True]
