import pytest

from bus.errors import FleetError
from bus.recording import inspect, messages
from fleet.testing import synthetic_recording


def test_round_trip():
    rec = synthetic_recording("alice", "alice/c1", "r1", steps=12)
    insp = inspect(rec)
    assert insp.rejection is None
    assert insp.meta.user == "alice" and insp.meta.steps == 12 and insp.meta.duration_s == pytest.approx(1.2)
    assert insp.message_counts["/controls"] == 12 and insp.message_counts["/episode/end"] == 1
    end = [m for t, _, m in messages(rec, ["/episode/end"])]
    assert end[0]["stop_reason"] == "goal_reached"


@pytest.mark.parametrize(("kw", "reason"), [
    ({"start_goal_m": 1.99}, "closer than 2.0 m"),
    ({"picked_up": True}, "picked up"),
    ({"stop_reason": "lunch"}, "unknown stop reason"),
    ({"mode": "autopilot"}, "unknown mode"),
])
def test_app_rules(kw, reason):
    assert reason in inspect(synthetic_recording("a", "a/c", "r", **kw)).rejection


@pytest.mark.parametrize("data", [b"", b"junk", synthetic_recording("a", "a/c", "r")[:-40]])
def test_not_a_recording(data):
    with pytest.raises(FleetError) as e:
        inspect(data)
    assert e.value.code == "not_a_recording"
