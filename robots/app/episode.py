"""One episode of the app as a pure state machine (the paper's app flow and stop reasons).

    idle -> checks -> armed -> driving -> stopped(reason) -> reviewed -> uploaded
                                 \\-> discarded (picked up, robot link lost, the discard button)

No I/O and no clock: every transition takes what it needs as arguments, so the sim and the real
robot share it and the tests drive it step by step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

from bus.recording import MIN_START_GOAL_M, MODES, STOP_REASONS


class Phase(StrEnum):
    IDLE = "idle"
    CHECKS = "checks"
    ARMED = "armed"
    DRIVING = "driving"
    STOPPED = "stopped"
    REVIEWED = "reviewed"
    UPLOADED = "uploaded"
    DISCARDED = "discarded"


class Refused(Exception):
    """A transition the app's rules do not allow; the message says why and what to do."""


@dataclass(frozen=True)
class OperatorInput:
    """The operator's controller at one step. `alive`: the controller is connected and reporting.
    `deadman`: the button that permits automatic drive is held. left/right: teleop wheel commands
    in [-1, 1]. `stop` ends the recording (teleop); `discard` throws it away at any time."""

    alive: bool = True
    deadman: bool = False
    left: float = 0.0
    right: float = 0.0
    stop: bool = False
    discard: bool = False


@dataclass(frozen=True)
class StepInputs:
    now_ns: int
    position: tuple[float, float]  # relative to the start, in the start frame
    operator: OperatorInput
    command: tuple[float, float]  # what would drive this step: the operator's (teleop) or the policy's
    bumped: bool = False
    tracking_lost: bool = False
    picked_up: bool = False
    robot_connected: bool = True


@dataclass(frozen=True)
class Episode:
    phase: Phase = Phase.IDLE
    request_id: str = ""
    claim_id: str = ""
    mode: str = "teleop"
    policy_version: str = ""
    task: str = ""
    goal: tuple[float, float] = (0.0, 0.0)  # in the start frame
    stop_reason: str = ""
    discard_reason: str = ""
    failed_checks: tuple[str, ...] = ()
    started_ns: int = 0
    ended_ns: int = 0
    goal_radius_m: float = 0.25
    max_duration_s: float = 120.0

    @property
    def start_goal_m(self) -> float:
        return math.hypot(*self.goal)

    @property
    def uploadable(self) -> bool:
        """Tracking lost is kept only in automatic drive (it teaches the policy ARCore's limits); in
        teleop it is a bad recording, as in the paper."""
        return self.phase == Phase.STOPPED and not (self.stop_reason == "tracking_lost" and self.mode == "teleop")


def claimed(ep: Episode, request_id: str, claim_id: str, policy: str, task: str) -> Episode:
    """A claim for a request was granted: the pre-recording checks come next."""
    if ep.phase not in (Phase.IDLE, Phase.UPLOADED, Phase.DISCARDED):
        raise Refused(f"an episode is {ep.phase}; finish or discard it before taking another request")
    mode = "teleop" if policy == "teleop" else "policy"
    assert mode in MODES
    return Episode(Phase.CHECKS, request_id, claim_id, mode, "" if mode == "teleop" else policy, task,
                   goal_radius_m=ep.goal_radius_m, max_duration_s=ep.max_duration_s)


def checked(ep: Episode, failed: tuple[str, ...]) -> Episode:
    """The checks ran; armed only when none failed (the worker fixes the failures and checks again)."""
    if ep.phase not in (Phase.CHECKS, Phase.ARMED):
        raise Refused(f"checks belong before driving; the episode is {ep.phase}")
    return replace(ep, phase=Phase.ARMED if not failed else Phase.CHECKS, failed_checks=tuple(failed))


def start(ep: Episode, goal: tuple[float, float], now_ns: int, picked_up: bool = False) -> Episode:
    """Start driving toward `goal` (start frame). Refuses a goal closer than 2 m and a lifted robot."""
    if ep.phase != Phase.ARMED:
        raise Refused(f"the episode is {ep.phase}: pass the checks first" if ep.phase == Phase.CHECKS
                      else f"cannot start an episode that is {ep.phase}")
    if math.hypot(*goal) < MIN_START_GOAL_M:
        raise Refused(f"start and goal are {math.hypot(*goal):.2f} m apart; place the goal at least "
                      f"{MIN_START_GOAL_M} m away")
    if picked_up:
        raise Refused("the robot is picked up; put it on the floor at the start")
    return replace(ep, phase=Phase.DRIVING, goal=(float(goal[0]), float(goal[1])), started_ns=now_ns)


def _stop(ep: Episode, reason: str, now_ns: int) -> Episode:
    assert reason in STOP_REASONS
    return replace(ep, phase=Phase.STOPPED, stop_reason=reason, ended_ns=now_ns)


def _discard(ep: Episode, why: str, now_ns: int) -> Episode:
    return replace(ep, phase=Phase.DISCARDED, discard_reason=why, ended_ns=now_ns)


def step(ep: Episode, s: StepInputs) -> tuple[Episode, tuple[float, float]]:
    """One control step: the next episode and the wheel command to apply (0, 0 unless driving on).

    The order matters: a lifted robot or a dead robot link make the data worthless (discard); a bump
    is a collision even at the goal; tracking loss makes the goal test meaningless; the operator and
    the clock come last."""
    if ep.phase != Phase.DRIVING:
        return ep, (0.0, 0.0)
    op = s.operator
    if op.discard:
        return _discard(ep, "discarded by the operator", s.now_ns), (0.0, 0.0)
    if s.picked_up:
        return _discard(ep, "the robot was picked up; start a new recording", s.now_ns), (0.0, 0.0)
    if not s.robot_connected:
        return _discard(ep, "the robot's serial link was lost; reconnect it and record again", s.now_ns), (0.0, 0.0)
    if s.bumped:
        return _stop(ep, "collision", s.now_ns), (0.0, 0.0)
    if s.tracking_lost:
        return _stop(ep, "tracking_lost", s.now_ns), (0.0, 0.0)
    if math.dist(s.position, ep.goal) <= ep.goal_radius_m:
        return _stop(ep, "goal_reached", s.now_ns), (0.0, 0.0)
    # The dead-man rule: automatic drive only while the button is held; a controller that stops
    # reporting counts as released.
    released = not op.alive or op.stop or (ep.mode == "policy" and not op.deadman)
    if released:
        return _stop(ep, "operator_release", s.now_ns), (0.0, 0.0)
    if s.now_ns - ep.started_ns >= ep.max_duration_s * 1e9:
        return _stop(ep, "timeout", s.now_ns), (0.0, 0.0)
    left, right = (max(-1.0, min(1.0, float(c))) for c in s.command)
    return ep, (left, right)


def review(ep: Episode, keep: bool, stop_reason: str | None = None) -> Episode:
    """The worker reviewed the recording. After an operator release they name the stop reason."""
    if ep.phase != Phase.STOPPED:
        raise Refused(f"only a stopped episode can be reviewed; this one is {ep.phase}")
    if not keep:
        return replace(ep, phase=Phase.DISCARDED, discard_reason="discarded at review")
    if not ep.uploadable:
        raise Refused("tracking was lost in teleop: this recording cannot be uploaded; discard it and record again")
    reason = ep.stop_reason
    if stop_reason is not None and stop_reason != reason:
        if reason != "operator_release":
            raise Refused(f"the app set the stop reason {reason!r}; only an operator release may be renamed")
        if stop_reason not in STOP_REASONS:
            raise Refused(f"unknown stop reason {stop_reason!r}; use one of {', '.join(STOP_REASONS)}")
        reason = stop_reason
    return replace(ep, phase=Phase.REVIEWED, stop_reason=reason)


def uploaded(ep: Episode) -> Episode:
    if ep.phase != Phase.REVIEWED:
        raise Refused(f"only a reviewed episode is uploaded; this one is {ep.phase}")
    return replace(ep, phase=Phase.UPLOADED)
