"""The parts of robots/sim that let one process host many robots, off the bus: the fair driving slots, worlds
lent per episode, sim work on the stepping thread, worker sessions without Zenoh's shared-memory pool."""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

from robots.sim.drive import RigPool, SimDrive
from robots.sim.link import SimBusConfig
from robots.sim.stepper import Slots, Stepper, StepperStopped


def test_slots_go_to_the_robot_that_waited_longest():
    slots, stop = Slots(1), threading.Event()
    assert slots.acquire(stop.is_set)
    order: list[int] = []

    def robot(i: int) -> None:
        assert slots.acquire(stop.is_set)
        order.append(i)
        slots.release()

    threads = []
    for i in range(5):
        threads.append(threading.Thread(target=robot, args=(i,)))
        threads[-1].start()
        time.sleep(0.05)  # each one queues behind the last
    slots.release()
    for t in threads:
        t.join(5)
    assert order == [0, 1, 2, 3, 4]
    # The robot that gives a slot back does not take it again ahead of one waiting.
    assert slots.acquire(stop.is_set)
    got: list[str] = []
    waiter = threading.Thread(target=lambda: got.append("waiter") if slots.acquire(stop.is_set) else None)
    waiter.start()
    time.sleep(0.05)
    slots.release()
    waiter.join(5)
    assert got == ["waiter"]
    stop.set()
    assert not slots.acquire(stop.is_set)  # stopping: no wait forever


def test_worlds_are_lent_per_episode_and_reused():
    pool = RigPool()
    drives = [SimDrive("alice", f"alice-r{i}", i, seed=1, max_duration_s=1.0, pool=pool) for i in range(4)]
    for _ in range(2):
        for d in drives:  # one after the other: one world serves them all
            assert d.begin("req", f"alice/c{d.episodes}", "teleop", "t", lambda: True) == []
            assert d.rig is not None
            while d.step():
                pass
            assert d.review() is not None and d.rig is None
    assert pool.made == 1
    both = drives[:2]
    for d in both:
        d.begin("req", "alice/cx", "teleop", "t", lambda: True)
    assert pool.made == 2 and both[0].rig is not both[1].rig
    both[0].abandon()
    assert both[0].rig is None  # an abandoned episode gives its world back too
    pool.close()


def test_sim_work_runs_on_the_stepping_thread():
    stepper = Stepper()
    try:
        assert stepper.call(threading.current_thread).name == "stepper"
        try:
            stepper.call(lambda: 1 / 0)
        except ZeroDivisionError:
            pass
        else:
            raise AssertionError("the error of the call is the caller's")
    finally:
        stepper.close()
    try:
        stepper.call(lambda: None)
    except StepperStopped:
        pass
    else:
        raise AssertionError("a stopped stepper takes no more work")


def test_sim_worker_sessions_have_no_shared_memory_pool():
    cfg = SimBusConfig(endpoints=["tcp/127.0.0.1:7447"], user="alice", password="k")
    z = cfg.zenoh_config(persistent=True)
    assert z["transport"]["shared_memory"] == {"enabled": False}
    assert z["transport"]["auth"]["usrpwd"]["user"] == "alice"  # the robot's config otherwise


def test_a_workers_robots_share_one_look_at_the_requests_until_news():
    from robots.app.fleet_link import UserBus

    bus = UserBus(SimBusConfig(user="alice", password="k"), "alice")
    calls: list[str] = []
    bus.call = lambda command, body=None, timeout=5.0: calls.append(command) or [{"request_id": "r1"}]  # type: ignore
    a, b = bus.add("alice-r0", Path(tempfile.mkdtemp()) / "a"), bus.add("alice-r1", Path(tempfile.mkdtemp()) / "b")
    assert a.requests() == b.requests() == [{"request_id": "r1"}]
    assert calls == ["requests"]  # one call for both robots
    assert not a.wait_news(0.01)
    bus._on_notify(None)  # type: ignore[arg-type]  # a request changed
    assert a.wait_news(0.01) and b.wait_news(0.01)
    b.requests()
    assert calls == ["requests", "requests"]  # the notification made the answer stale
    assert not b.wait_news(0.01) and a.wait_news(0.01)  # b has looked since; a has not


def test_a_process_loads_one_model_hash_once_for_its_workers():
    from robots.sim.models import SharedRunners

    shared, loads = SharedRunners(keep=2), []

    def load(name: str):
        loads.append(name)
        return name

    assert shared.get("sha1", lambda: load("one")) == shared.get("sha1", lambda: load("again")) == "one"
    shared.get("sha2", lambda: load("two"))
    shared.get("sha3", lambda: load("three"))
    shared.get("sha1", lambda: load("one back"))  # the oldest was dropped (keep=2): loaded again
    assert loads == ["one", "two", "three", "one back"]
