"""The pure episode state machine: the app's flow, stop reasons, refusals and the dead-man rule."""

from __future__ import annotations

import pytest

from robots.app import episode as E
from robots.app.episode import OperatorInput, Phase, Refused, StepInputs

S = 1_000_000_000
TELEOP = OperatorInput(left=0.5, right=0.5)


def driving(policy: str = "teleop", goal=(3.0, 0.0)) -> E.Episode:
    ep = E.claimed(E.Episode(), "req", "alice/c1", policy, "to the kitchen")
    ep = E.checked(ep, ())
    return E.start(ep, goal, 0)


def at(ep, t_s=1.0, pos=(0.5, 0.0), op=TELEOP, cmd=(0.5, 0.5), **kw):
    return E.step(ep, StepInputs(int(t_s * S), pos, op, cmd, **kw))


def test_the_flow_to_upload():
    ep = driving()
    ep, cmd = at(ep)
    assert ep.phase == Phase.DRIVING and cmd == (0.5, 0.5)
    ep, cmd = at(ep, 5.0, pos=(2.9, 0.1))
    assert ep.phase == Phase.STOPPED and ep.stop_reason == "goal_reached" and cmd == (0.0, 0.0)
    assert ep.ended_ns == 5 * S
    ep = E.review(ep, keep=True)
    assert ep.phase == Phase.REVIEWED
    assert E.uploaded(ep).phase == Phase.UPLOADED


def test_checks_must_pass_before_start():
    ep = E.claimed(E.Episode(), "req", "c", "teleop", "t")
    ep = E.checked(ep, ("robot_battery",))
    assert ep.phase == Phase.CHECKS and ep.failed_checks == ("robot_battery",)
    with pytest.raises(Refused, match="pass the checks"):
        E.start(ep, (3.0, 0.0), 0)


def test_refuses_a_goal_closer_than_two_metres_and_a_lifted_robot():
    ep = E.checked(E.claimed(E.Episode(), "req", "c", "teleop", "t"), ())
    with pytest.raises(Refused, match=r"at least 2\.0 m"):
        E.start(ep, (1.2, 1.2), 0)
    with pytest.raises(Refused, match="picked up"):
        E.start(ep, (3.0, 0.0), 0, picked_up=True)


@pytest.mark.parametrize(("kw", "reason"), [
    ({"bumped": True}, "collision"),
    ({"tracking_lost": True}, "tracking_lost"),
    ({"op": OperatorInput(alive=False)}, "operator_release"),
    ({"op": OperatorInput(stop=True)}, "operator_release"),
    ({"t_s": 121.0}, "timeout"),
])
def test_stop_reasons(kw, reason):
    ep, cmd = at(driving(), **kw)
    assert (ep.phase, ep.stop_reason, cmd) == (Phase.STOPPED, reason, (0.0, 0.0))


def test_a_bump_at_the_goal_is_a_collision():
    ep, _ = at(driving(), pos=(3.0, 0.0), bumped=True)
    assert ep.stop_reason == "collision"


@pytest.mark.parametrize(("kw", "why"), [
    ({"picked_up": True}, "picked up"),
    ({"robot_connected": False}, "serial link"),
    ({"op": OperatorInput(discard=True)}, "operator"),
])
def test_discards(kw, why):
    ep, cmd = at(driving(), **kw)
    assert ep.phase == Phase.DISCARDED and why in ep.discard_reason and cmd == (0.0, 0.0)


def test_dead_man_rule_in_policy_mode():
    ep = driving("v7")
    assert ep.mode == "policy" and ep.policy_version == "v7"
    held = OperatorInput(deadman=True)
    ep, cmd = at(ep, op=held, cmd=(0.8, 0.6))
    assert ep.phase == Phase.DRIVING and cmd == (0.8, 0.6)
    ep, cmd = at(ep, 1.1, op=OperatorInput(deadman=False), cmd=(0.8, 0.6))
    assert ep.stop_reason == "operator_release" and cmd == (0.0, 0.0)


def test_teleop_needs_no_dead_man_and_commands_are_clamped():
    ep, cmd = at(driving(), op=OperatorInput(deadman=False), cmd=(2.0, -3.0))
    assert ep.phase == Phase.DRIVING and cmd == (1.0, -1.0)


def test_tracking_lost_uploads_only_in_automatic_drive():
    teleop, _ = at(driving(), tracking_lost=True)
    assert not teleop.uploadable
    with pytest.raises(Refused, match="cannot be uploaded"):
        E.review(teleop, keep=True)
    assert E.review(teleop, keep=False).phase == Phase.DISCARDED
    auto, _ = at(driving("v1"), op=OperatorInput(deadman=True), tracking_lost=True)
    assert auto.uploadable and E.review(auto, keep=True).stop_reason == "tracking_lost"


def test_only_an_operator_release_may_be_renamed_at_review():
    released, _ = at(driving(), op=OperatorInput(stop=True))
    assert E.review(released, True, "goal_reached").stop_reason == "goal_reached"
    with pytest.raises(Refused, match="unknown stop reason"):
        E.review(released, True, "bored")
    bumped, _ = at(driving(), bumped=True)
    with pytest.raises(Refused, match="only an operator release"):
        E.review(bumped, True, "goal_reached")


def test_no_second_claim_while_an_episode_runs_and_no_command_when_not_driving():
    ep = driving()
    with pytest.raises(Refused, match="finish or discard"):
        E.claimed(ep, "r2", "c2", "teleop", "t")
    armed = E.checked(E.claimed(E.Episode(), "req", "c", "teleop", "t"), ())
    assert at(armed) == (armed, (0.0, 0.0))
