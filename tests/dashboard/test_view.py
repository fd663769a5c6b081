"""The dashboard's view as a pure fold: no bus, no browser."""

import random
import statistics

import pytest

from bus.envelope import Event
from contracts.motors import MIN_EPISODES, MIN_ROBOT_EPISODES
from services.dashboard.order import Reorder
from services.dashboard.view import WINDOW, View, apply, presence, snapshot

S = 1_000_000_000


class Stream:
    """Numbers events of one stream the way its one writer does."""

    def __init__(self, name: str):
        self.name = name
        self.seq = 0

    def __call__(self, type_: str, **body) -> Event:
        self.seq += 1
        return Event(self.name, self.seq, type_, self.seq * S, self.name, f"c{self.seq}", body)


def episode(gw: Stream, *, accepted=True, user="alice", robot="r1", rid="req1", claim="alice/c1", duration=2.0,
            stop="goal_reached", reason="") -> Event:
    return gw("episode.accepted" if accepted else "episode.rejected", sha=f"{gw.seq:064x}", user=user, robot=robot,
              request_id=rid, claim_id=claim, reason=reason, mode="teleop", policy_version="", stop_reason=stop,
              duration_s=duration, steps=20, size=1000)


def gateway_story() -> list[Event]:
    gw = Stream("gateway")
    return [
        gw("user.added", name="alice"),  # published without its secret fields
        gw("user.added", name="bob"),
        gw("request.created", request_id="req1", policy="teleop", task="to the kitchen", users=["*"], episodes=2,
           lease_s=120.0, expires_ns=10**20),
        gw("request.claimed", claim_id="alice/c1", request_id="req1", user="alice", robot="r1", lease_until_ns=10**19),
        gw("request.claimed", claim_id="bob/c2", request_id="req1", user="bob", robot="b7", lease_until_ns=10**19),
        gw("claim.renewed", claim_id="bob/c2", lease_until_ns=10**19 + 1),
        episode(gw, accepted=False, user="bob", robot="b7", claim="bob/c2", reason="picked up", stop="collision"),
        episode(gw, duration=2.5),
        gw("request.claimed", claim_id="bob/c3", request_id="req1", user="bob", robot="b7", lease_until_ns=10**19),
        episode(gw, user="bob", robot="b7", claim="bob/c3", duration=4.0, stop="timeout"),
        gw("request.created", request_id="req2", policy="control-v1", task="t2", users=["alice"], episodes=3,
           lease_s=60.0, expires_ns=10**20),
        gw("request.claimed", claim_id="alice/c4", request_id="req2", user="alice", robot="r1", lease_until_ns=1),
        gw("claim.expired", claim_id="alice/c4", request_id="req2"),
        gw("request.claimed", claim_id="alice/c5", request_id="req2", user="alice", robot="r1", lease_until_ns=1),
        gw("user.disabled", name="bob"),
    ]


def registry_story() -> list[Event]:
    rg = Stream("registry")

    def published(n: int, episodes: int, success: float, parent: str = "") -> Event:
        return rg("version.published", version=f"control-v{n}", kind="control", sha="a" * 64, size=10, spec={},
                  parent=parent, episodes=episodes, steps=1000 * n,
                  figures={"success_rate": success, "spl": success / 2}, note="")

    return [
        published(1, 0, 0.2),
        rg("version.promoted", version="control-v1", kind="control"),
        published(2, 40, 0.5, "control-v1"),
        rg("version.promoted", version="control-v2", kind="control"),
        rg("version.published", version="perception-v1", kind="perception", sha="b" * 64, size=10, spec={},
           parent="", episodes=0, steps=0, figures={"miou": 0.7}, note="unet"),
        published(3, 80, 0.4, "control-v2"),
        rg("version.rolled_back", kind="control", version="control-v1", **{"from": "control-v2"}),
    ]


def fold(events) -> View:
    v = View()
    for ev in events:
        apply(v, ev)
    return v


def test_the_whole_story_folds_into_what_the_page_shows():
    v = fold(gateway_story() + registry_story())
    snap = snapshot(v)
    assert snap["seq"] == {"gateway": 15, "registry": 7, "learner": 0}
    assert snap["requests"]["counts"] == {"closed": 1, "open": 1}
    (open_req,) = snap["requests"]["open"]
    assert (open_req["request_id"], open_req["claimed"], open_req["free"], open_req["done"]) == ("req2", 1, 2, 0)
    assert open_req["claims"] == [{"user": "alice", "robot": "r1"}]
    assert snap["requests"]["finished"][0]["request_id"] == "req1"
    workers = {w["user"]: w for w in snap["workers"]}
    assert workers["alice"]["recordings"] == 1 and workers["alice"]["total_s"] == pytest.approx(2.5)
    assert workers["bob"] == {**workers["bob"], "recordings": 1, "total_s": 4.0, "rejected": 1, "disabled": True}
    assert [r["accepted"] for r in snap["recent"]] == [True, True, False]  # newest first
    assert snap["recent"][-1]["reason"] == "picked up"

    versions = {p["version"]: p for p in snap["policies"]["versions"]}
    assert snap["policies"]["live"] == {"control": "control-v1"}  # rolled back
    assert versions["control-v1"]["live"] and not versions["control-v2"]["live"]
    assert versions["perception-v1"]["figures"] == {"miou": 0.7}
    # The policy curve: each control version's figures against the episodes it was trained on.
    assert [(p["version"], p["episodes"], p["figures"]["success_rate"]) for p in snap["curve"]["policy"]] == [
        ("control-v1", 0, 0.2), ("control-v2", 40, 0.5), ("control-v3", 80, 0.4)]
    # The episode curve: rolling acceptance, and goal reached among the accepted, one point per upload.
    assert [(p["n"], p["acceptance"], p["goal_rate"]) for p in snap["curve"]["episodes"]] == [
        (1, 0.0, 0.0), (2, 0.5, 1.0), (3, pytest.approx(2 / 3), 0.5)]


def test_the_learners_motor_ratios_flag_the_robot_whose_motor_is_off_the_fleets():
    ln = Stream("learner")

    def learned(robot: str, ratio: float | None) -> Event:
        return ln("episode.learned", sha=f"{ln.seq:064x}", gateway_seq=ln.seq, user="alice", robot=robot,
                  policy_version="control-v1", stop_reason="goal_reached", steps=50, transitions=49, wheel_ratio=ratio)

    def trained(version: str, parent: str, change: str, wheel_scale: list[float]) -> Event:
        return ln("version.trained", version=version, parent=parent, episodes=0, transitions=0, updates=0,
                  figures={"success_rate": 0.5}, promoted=True, change=change, wheel_scale=wheel_scale)

    story = [trained("control-v1", "", "trained", [1.0, 1.0])]
    story += [learned(r, 0.8 + 0.001 * i) for i in range(MIN_EPISODES) for r in ("r1", "r2", "r3")]
    story += [learned("r4", 0.6) for _ in range(MIN_ROBOT_EPISODES)] + [learned("r5", 0.6), learned("r1", None)]
    story += [trained("control-v2", "control-v1", "recalibrated", [1.0, 0.8]),
              ln("request.opened", request_id="learner-control-v2", policy_version="control-v2")]
    v = fold(registry_story() + story)
    motors = snapshot(v)["motors"]
    fleet = statistics.median(ev.body["wheel_ratio"] for ev in story if ev.body.get("wheel_ratio"))
    assert motors["fleet_ratio"] == pytest.approx(fleet)
    robots = {r["id"]: r for r in motors["robots"]}
    assert [rid for rid, r in robots.items() if r["check"]] == ["alice/r4"]  # 25 % weaker, measured enough
    assert robots["alice/r4"]["off"] == pytest.approx(0.6 / fleet - 1)
    assert not robots["alice/r5"]["check"] and robots["alice/r5"]["measured"] == 1  # one episode says too little
    assert robots["alice/r1"]["measured"] == MIN_EPISODES  # an episode that measured nothing is not counted
    versions = {p["version"]: p for p in snapshot(v)["policies"]["versions"]}
    assert (versions["control-v1"]["change"], versions["control-v2"]["change"]) == ("shipped", "recalibrated")
    assert versions["control-v2"]["wheel_scale"] == [1.0, 0.8] and "change" not in versions["perception-v1"]
    assert (v.unknown, v.malformed) == (0, 0)


def test_too_few_episodes_give_no_fleet_ratio_and_flag_nobody():
    ln = Stream("learner")
    v = fold([ln("episode.learned", sha="a" * 64, gateway_seq=1, user="bob", robot="b1", policy_version="v",
                 stop_reason="timeout", steps=5, transitions=4, wheel_ratio=0.5)])
    assert snapshot(v)["motors"] == {"fleet_ratio": None, "tolerance": 0.1, "robots": [
        {"id": "bob/b1", "measured": 1, "ratio": 0.5, "off": None, "check": False}]}


def test_presence_of_robots_and_services_and_the_claim_a_robot_holds():
    v = fold(gateway_story())
    presence(v, "robot", "alice/r1", True, 5 * S)
    presence(v, "robot", "alice/r1", True, 9 * S)  # heard again (history and the start-up get): still since 5 s
    presence(v, "robot", "bob/b7", True, 6 * S)
    presence(v, "service", "gateway", True, 1 * S)
    presence(v, "elsewhere", "x", True, 1 * S)  # a kind the page does not show
    snap = snapshot(v)
    assert snap["robots"] == [
        {"id": "alice/r1", "user": "alice", "robot": "r1", "since_ns": 5 * S, "request_id": "req2"},
        {"id": "bob/b7", "user": "bob", "robot": "b7", "since_ns": 6 * S, "request_id": ""}]
    assert snap["services"] == [{"name": "gateway", "since_ns": S}]
    presence(v, "robot", "alice/r1", False, 10 * S)
    presence(v, "robot", "nobody/x", False, 10 * S)
    assert [r["id"] for r in snapshot(v)["robots"]] == ["bob/b7"]


def test_an_event_applied_twice_changes_nothing_twice():
    events = gateway_story()
    once = snapshot(fold(events))
    twice = View()
    for ev in events:
        apply(twice, ev)
        apply(twice, ev)
    assert snapshot(twice) == once


def test_apply_refuses_an_event_that_skips_a_seq():
    events = gateway_story()
    with pytest.raises(ValueError, match="reorder first"):
        fold([events[0], events[2]])


def test_unknown_types_and_unreadable_bodies_are_counted_not_fatal():
    gw = Stream("gateway")
    v = fold([gw("user.added", name="alice"), gw("something.new", x=1), gw("request.claimed", claim_id="x"),
              gw("user.added", name="bob")])
    snap = snapshot(v)
    assert (snap["unknown_events"], snap["malformed_events"], snap["seq"]["gateway"]) == (1, 1, 4)
    assert [w["user"] for w in snap["workers"]] == ["alice", "bob"]
    assert apply(v, Event("labeler", 1, "x", 0, "labeler", "c", {})) is v and "labeler" not in v.seq


def test_reorder_holds_early_events_and_a_journal_fill_closes_the_hole():
    events = gateway_story()
    v, order = View(), Reorder()
    assert order.offer(v, events[0]) and order.offer(v, events[1])
    # Live delivery lost events 3-5 (seq 3..5) while the router reloaded; 6 and 7 arrive, 7 twice.
    for ev in (events[5], events[6], events[6]):
        assert not order.offer(v, ev)
    assert v.seq["gateway"] == 2 and order.holes(v) == {"gateway": 2}
    # The shell reads the journal after seq 2: it answers 3.. (overlapping what is held).
    for ev in events[2:]:
        order.offer(v, ev)
    assert order.holes(v) == {} and not order.pending["gateway"]
    assert snapshot(v) == snapshot(fold(events))
    assert not order.offer(v, events[3])  # a late live duplicate after the fill


def test_any_delivery_order_with_duplicates_folds_to_the_in_order_view():
    events = gateway_story() + registry_story()
    expected = snapshot(fold(events))
    rng = random.Random(7)
    for _ in range(50):
        heard = events + rng.sample(events, 10)  # some twice
        rng.shuffle(heard)
        v, order = View(), Reorder()
        for ev in heard:
            order.offer(v, ev)
        # What is still behind a hole comes from the journals, in order, as the shell reads them.
        for stream, after in order.holes(v).items():
            for ev in events:
                if ev.stream == stream and ev.seq > after:
                    order.offer(v, ev)
        assert snapshot(v) == expected


def test_reorder_bounds_what_it_holds():
    events = gateway_story()
    v, order = View(), Reorder(max_pending=3)
    for ev in events[1:]:
        order.offer(v, ev)
    assert len(order.pending["gateway"]) == 3
    for ev in events:  # the journal brings everything again
        order.offer(v, ev)
    assert v.seq["gateway"] == len(events)


def test_the_rolling_window_and_bounded_lists():
    gw = Stream("gateway")
    events = [gw("user.added", name="alice"),
              gw("request.created", request_id="req1", policy="teleop", task="t", users=["*"], episodes=10_000,
                 lease_s=1.0, expires_ns=10**20)]
    events += [episode(gw, accepted=i % 4 != 0, stop="goal_reached" if i % 2 else "collision", claim=f"alice/c{i}")
               for i in range(3 * WINDOW)]
    snap = snapshot(fold(events))
    last = snap["curve"]["episodes"][-1]
    assert last["n"] == 3 * WINDOW and last["acceptance"] == pytest.approx(0.75)
    assert last["goal_rate"] == pytest.approx((WINDOW / 2) / (0.75 * WINDOW))
    assert len(snap["recent"]) == 15
    assert snap["workers"][0]["recordings"] == sum(i % 4 != 0 for i in range(3 * WINDOW))
