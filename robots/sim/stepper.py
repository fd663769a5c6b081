"""Steps the episodes of all robots of a process round-robin in one thread: the sim is CPU-bound, and under
the GIL more stepping threads would only add switches. Bus work stays on the robots' own threads.

The other sim work of a robot (placing it in a new world, finishing its recording) also runs on this thread
(`call`): a robot thread that built a MuJoCo world would keep the stack pages the compiler touched, about a
megabyte per robot, resident for good; this way a robot's own thread only waits on the bus, and stays small."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

from robots.sim.drive import SimDrive

log = logging.getLogger(__name__)

T = TypeVar("T")


class StepperStopped(Exception):
    """The process is stopping: the stepper took no more work."""


class Stepper:
    def __init__(self, speed: float = 0.0):
        """speed: sim seconds per real second for each robot (0: as fast as the CPU allows)."""
        self.period_s = 0.1 / speed if speed > 0 else 0.0
        self._active: dict[int, tuple[SimDrive, threading.Event]] = {}
        self._calls: deque[tuple[Callable[[], Any], Future[Any]]] = deque()
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self.cpu_s = 0.0  # CPU seconds of the stepping thread: the sim itself, against the process's total
        self._thread = threading.Thread(target=self._loop, name="stepper", daemon=True)
        self._thread.start()

    def drive(self, d: SimDrive) -> bool:
        """Steps `d` until its episode ends (True) or the stepper stops (False); blocks the caller."""
        done = threading.Event()
        with self._cv:
            self._active[id(d)] = (d, done)
            self._cv.notify()
        while not done.wait(0.5):
            if self._stop.is_set():
                self._thread.join()  # its last round may still be stepping `d`
                break
        with self._cv:
            self._active.pop(id(d), None)
        return done.is_set()

    def call(self, fn: Callable[[], T]) -> T:
        """Runs fn() on the stepping thread, between two rounds; returns its result (or raises its error)."""
        fut: Future[T] = Future()
        with self._cv:
            if self._stop.is_set():
                raise StepperStopped()
            self._calls.append((fn, fut))
            self._cv.notify()
        while True:
            try:
                return fut.result(timeout=0.5)
            except TimeoutError:
                if self._stop.is_set() and not self._thread.is_alive() and not fut.done():
                    raise StepperStopped() from None

    def _run_calls(self) -> None:
        while True:
            with self._cv:
                if not self._calls:
                    return
                fn, fut = self._calls.popleft()
            try:
                fut.set_result(fn())
            except BaseException as e:  # handed to the caller
                fut.set_exception(e)

    def _loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._cv:
                while not self._active and not self._calls and not self._stop.is_set():
                    self._cv.wait(0.5)
                active = list(self._active.values())
            self._run_calls()
            for d, done in active:
                if done.is_set():
                    continue
                try:
                    driving = d.step()
                except Exception:  # one robot's broken episode (a bad model) must not stop the others
                    log.exception("%s: the episode failed; it is discarded", d.robot)
                    d.abandon()
                    driving = False
                if not driving:
                    done.set()
            self.cpu_s = time.thread_time()
            if self.period_s:
                next_t = max(next_t + self.period_s, time.monotonic() - self.period_s)
                self._stop.wait(max(0.0, next_t - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        self._thread.join(timeout=5)
        with self._cv:
            calls, self._calls = list(self._calls), deque()
        for _, fut in calls:
            fut.set_exception(StepperStopped())


class Slots:
    """How many robots of a process drive at once: a semaphore that hands a freed slot to the robot that
    has waited longest (threading.Semaphore lets the robot that just gave one back take it again)."""

    def __init__(self, n: int):
        self.n = n
        self._free = n
        self._waiting: deque[threading.Event] = deque()
        self._lock = threading.Lock()

    def acquire(self, stop: Callable[[], bool]) -> bool:
        """Waits for a slot, in turn; False once `stop()` is true."""
        with self._lock:
            if self._free > 0 and not self._waiting:
                self._free -= 1
                return True
            mine = threading.Event()
            self._waiting.append(mine)
        while not mine.wait(0.5):
            if stop():
                with self._lock:
                    if mine.is_set():  # handed over just now
                        break
                    self._waiting.remove(mine)
                return False
        return True

    def release(self) -> None:
        with self._lock:
            if self._waiting:
                self._waiting.popleft().set()
            else:
                self._free += 1
