"""Simulated robots off the bus: the sim worker's planner-based driving, the app on the sim's adapters to a
recording the gateway's own check accepts, policy mode with the shipped policy, determinism."""

from __future__ import annotations

import collections
import itertools
import math
from pathlib import Path

from bus import recording
from contracts.policy.worlds import WorldPlan, episode_seed
from robots.app import episode as E
from robots.app.policy import PolicyRunner
from robots.sim.drive import SimDrive
from sim.envspec import Ranges
from sim.gaps import Gaps

POLICY = Path(__file__).resolve().parents[2] / "services" / "learner" / "pretrained" / "policy.onnx"
EASY = WorldPlan(gaps=Gaps(), ranges=Ranges(rooms=(1, 2), obstacles_per_room=(0, 2)))


def drive_one(d: SimDrive, policy: str = "teleop",
              runner: PolicyRunner | None = None) -> tuple[E.Episode, bytes | None]:
    assert d.begin("req", f"alice/c{d.episodes}", policy, "drive to the goal", lambda: True, runner) == []
    while d.step():
        pass
    data = d.review()
    return d.app.ep, data


def test_the_sim_worker_reaches_goals_around_obstacles():
    d = SimDrive("alice", "alice-r0", 0, seed=11, plan=EASY)
    reasons = collections.Counter(drive_one(d)[0].stop_reason for _ in range(20))
    # Seeded: 20 of 20 reached the goal when this was written; a worker that hits things or gets lost fails.
    assert reasons["goal_reached"] >= 17, reasons
    assert reasons["collision"] <= 2, reasons


def test_a_teleop_episode_in_the_field_distribution_is_a_valid_recording():
    d = SimDrive("alice", "alice-r0", 3, seed=5)  # unseen layouts, noisy actuation and tracking
    assert d.plan.split == "eval"
    ep, data = drive_one(d)
    assert ep.phase == E.Phase.REVIEWED and data is not None
    insp = recording.inspect(data)
    assert insp.rejection is None
    assert insp.meta.user == "alice" and insp.meta.robot == "alice-r0" and insp.meta.mode == "teleop"
    assert insp.meta.start_goal_m >= 2.0 and insp.meta.steps == insp.message_counts["/controls"] > 10
    assert {"/pose", "/tracking", "/odometry", "/sonar", "/battery", "/imu", "/goal"} <= set(insp.message_counts)
    assert "/camera/image" not in insp.message_counts  # images only with --camera
    # 10 Hz in the recording's clock, whatever the process's speed.
    stamps = [t for _, t, _ in recording.messages(data, ["/controls"])]
    assert {b - a for a, b in itertools.pairwise(stamps)} == {100_000_000}
    assert d.world_seed >= 1_000_000_000


def test_episodes_are_deterministic_by_seed_robot_and_number():
    def controls(seed: int, index: int) -> list[list[float]]:
        d = SimDrive("alice", "alice-r0", index, seed=seed)
        drive_one(d)
        _, data = drive_one(d)  # the second episode
        return [[m["left"], m["right"]] for _, _, m in recording.messages(data, ["/controls"])]

    assert controls(1, 2) == controls(1, 2)
    assert controls(1, 2) != controls(1, 3)
    assert episode_seed(1, 2, 1) != episode_seed(2, 2, 1)


def test_policy_mode_runs_the_shipped_policy_under_the_dead_man():
    runner = PolicyRunner(POLICY)
    d = SimDrive("alice", "alice-r0", 0, seed=2, max_duration_s=60)
    outcomes = collections.Counter()
    for _ in range(4):
        ep, data = drive_one(d, "control-v1", runner)
        outcomes[ep.stop_reason] += 1
        assert data is not None and ep.mode == "policy"
        insp = recording.inspect(data)
        assert insp.rejection is None and insp.meta.policy_version == "control-v1"
        steps = [m for _, _, m in recording.messages(data, ["/policy"])]
        assert len(steps) == insp.meta.steps and len(steps[0]["observation"]) == 170
        assert {s["version"] for s in steps} == {"control-v1"}
    assert outcomes["goal_reached"] >= 1, outcomes


def test_the_camera_records_jpeg_frames_when_asked():
    d = SimDrive("alice", "alice-r0", 0, seed=4, camera=True, max_duration_s=3)
    _, data = drive_one(d)
    assert data is not None
    frames = [m for _, _, m in recording.messages(data, ["/camera/image"])]
    assert 20 <= len(frames) <= 32 and frames[0]["format"] == "jpeg"


def test_a_process_stopping_mid_episode_discards_it():
    d = SimDrive("alice", "alice-r0", 0, seed=4)
    d.begin("req", "alice/c1", "teleop", "t", lambda: True)
    d.step()
    d.abandon()
    assert d.app.ep.phase == E.Phase.DISCARDED and d.review() is None


def test_a_failed_check_does_not_start():
    d = SimDrive("alice", "alice-r0", 0, seed=4)
    assert d.begin("req", "alice/c1", "teleop", "t", lambda: False) == ["network"]
    assert d.app.ep.phase == E.Phase.CHECKS


def test_policy_mode_with_waypoints_records_the_goal_features_it_drove_by():
    runner = PolicyRunner(POLICY)

    def gaps(waypoints: bool) -> list[float]:
        """Per policy step: the straight distance to the goal less the recorded goal distance."""
        d = SimDrive("alice", "alice-r0", 0, seed=3, max_duration_s=60, waypoints=waypoints)
        _, data = drive_one(d, "control-v1", runner)
        assert data is not None and recording.inspect(data).rejection is None
        msgs = list(recording.messages(data, ["/goal", "/pose", "/policy"]))
        goal = next(m["pose"]["position"] for t, _, m in msgs if t == "/goal")
        poses = [m["pose"]["position"] for t, _, m in msgs if t == "/pose"]
        steps = [m["observation"][-34:-32] for t, _, m in msgs if t == "/policy"]  # the newest frame's goal
        assert {m["toward"] for t, _, m in msgs if t == "/policy"} == {"waypoints" if waypoints else "goal"}
        return [min(math.dist((p["x"], p["y"]), (goal["x"], goal["y"])), 5.0) - d
                for p, (d, _) in zip(poses, steps, strict=False)]

    assert max(abs(g) for g in gaps(False)) < 1e-3  # straight at the goal
    assert max(gaps(True)) > 0.3, "some steps aimed at a waypoint short of the goal"
