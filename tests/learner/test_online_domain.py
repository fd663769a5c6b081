"""The online learner's pure core: episodes learned once, versions recorded once, the gateway cursor."""

import pytest

from bus.domain import Answer, Command, Draft
from bus.envelope import Event
from bus.errors import FleetError
from services.learner.domain import DOMAIN, LearnerState, decide, status

apply = DOMAIN.step  # one event, decoded and applied

SHA = "a" * 64


def cmd(name: str, body: dict) -> Command:
    return Command(name, "c1", DOMAIN.service_commands[name].body.parse(body, name), None, 0)


def learned(sha: str = SHA, seq: int = 7, transitions: int = 50) -> dict:
    return {"sha": sha, "gateway_seq": seq, "user": "alice", "robot": "alice-r0", "policy_version": "control-v1",
            "stop_reason": "goal_reached", "steps": 51, "transitions": transitions}


def event(type_: str, body: dict, seq: int = 1) -> Event:
    return Event(stream="learner", seq=seq, type=type_, time_ns=0, source="learner", causation="c", body=body)


def trained(version: str, episodes: int) -> dict:
    return {"version": version, "parent": "", "episodes": episodes, "transitions": 10, "updates": 5,
            "figures": {"success_rate": 0.5, "spl": 0.4}, "promoted": True}


def test_an_episode_is_learned_once_and_moves_the_gateway_cursor():
    s = LearnerState()
    drafts = decide(s, cmd("learn", learned()))
    assert drafts == [Draft("episode.learned", {**learned(), "wheel_ratio": None})]  # as `learn` validated it
    s = apply(s, event("episode.learned", learned()))
    assert s.gateway_seq == 7 and s.transitions == 50
    again = decide(s, cmd("learn", learned(seq=9)))
    assert isinstance(again, Answer) and again.result["duplicate"] and again.result["gateway_seq"] == 7
    # an older episode learned later (a refetch) never moves the cursor back
    s = apply(s, event("episode.learned", learned("b" * 64, seq=3, transitions=0), seq=2))
    assert s.gateway_seq == 7 and s.transitions == 50


def test_versions_count_the_episodes_with_transitions_since_the_last_one():
    s = LearnerState()
    for i, n in enumerate((40, 0, 30)):
        s = apply(s, event("episode.learned", learned(f"{i}" * 64, seq=i, transitions=n), seq=i + 1))
    assert s.since_last_version() == 2  # the teleop one (0 transitions) does not count
    s = apply(s, event("version.trained", trained("control-v2", 2), seq=4))
    assert s.since_last_version() == 0
    with pytest.raises(FleetError) as e:
        decide(s, cmd("trained", trained("control-v2", 3)))
    assert e.value.code == "conflict"
    st = status(s)
    assert st["live"] == "control-v2" and st["episodes"] == 3 and st["episodes_with_transitions"] == 2


def test_request_opened_is_idempotent_and_unknown_events_are_refused():
    opened = {"request_id": "learner-control-v1", "policy_version": "control-v1"}
    s = apply(LearnerState(), event("request.opened", opened))
    assert isinstance(decide(s, cmd("opened", opened)), Answer)
    with pytest.raises(ValueError):
        apply(s, event("version.deleted", {}))


def test_the_commands_validate_their_fields():
    spec = DOMAIN.service_commands["learn"].schema
    from bus.schema import validate

    with pytest.raises(FleetError) as e:
        validate(spec, {**learned(), "sha": "short", "steps": -1}, "learn")
    assert {"sha", "steps"} <= set(e.value.fields)


def test_the_fleets_wheel_ratio_comes_from_the_learned_episodes_and_recalibrations_are_not_training():
    from bus.schema import validate

    s = LearnerState()
    for i in range(11):
        ratio = None if i == 0 else 0.8 + 0.01 * (i % 3)  # the first measured nothing (a teleop stall, say)
        s = apply(s, event("episode.learned", {**learned(f"{i:02d}" * 32, seq=i), "wheel_ratio": ratio}, seq=i + 1))
    st = status(s)
    assert st["wheel_ratio_episodes"] == 10 and st["wheel_ratio"] == pytest.approx(0.81)
    assert status(apply(LearnerState(), event("episode.learned", learned())))["wheel_ratio"] is None  # none measured
    # a recalibrated version does not reset the count of episodes toward the next trained one
    s = apply(s, event("version.trained", {**trained("control-v2", 11), "change": "recalibrated",
                                           "wheel_scale": [1.0, 0.81]}))
    assert s.since_last_version() == 11
    specs = DOMAIN.service_commands
    clean = validate(specs["trained"].schema, trained("control-v3", 11), "trained")
    assert clean["change"] == "trained" and clean["wheel_scale"] == [1.0, 1.0]  # what versions before it meant
    with pytest.raises(FleetError) as e:
        validate(specs["trained"].schema, {**trained("v", 1), "change": "renamed", "wheel_scale": [1.2, 1.0]}, "t")
    assert {"change", "wheel_scale"} <= set(e.value.fields)
    with pytest.raises(FleetError) as e:
        validate(specs["learn"].schema, {**learned(), "wheel_ratio": -0.5}, "learn")
    assert "wheel_ratio" in e.value.fields
