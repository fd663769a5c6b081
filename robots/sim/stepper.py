"""Steps the episodes of all robots of a process round-robin in one thread: the sim is CPU-bound, and under
the GIL more stepping threads would only add switches. Bus work stays on the robots' own threads."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

from robots.sim.drive import SimDrive

log = logging.getLogger(__name__)


class Stepper:
    def __init__(self, speed: float = 0.0):
        """speed: sim seconds per real second for each robot (0: as fast as the CPU allows)."""
        self.period_s = 0.1 / speed if speed > 0 else 0.0
        self._active: dict[int, tuple[SimDrive, threading.Event]] = {}
        self._cv = threading.Condition()
        self._stop = threading.Event()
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

    def _loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._cv:
                while not self._active and not self._stop.is_set():
                    self._cv.wait(0.5)
                active = list(self._active.values())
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
            if self.period_s:
                next_t = max(next_t + self.period_s, time.monotonic() - self.period_s)
                self._stop.wait(max(0.0, next_t - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        self._thread.join(timeout=5)


class Slots:
    """How many robots of a process drive at once: a semaphore that hands a freed slot to the robot that
    has waited longest (threading.Semaphore lets the robot that just gave one back take it again)."""

    def __init__(self, n: int):
        self.n = n
        self._free = n
        self._waiting: deque[threading.Event] = deque()
        self._lock = threading.Lock()

    def acquire(self, stop: threading.Event) -> bool:
        """Waits for a slot, in turn; False once `stop` is set."""
        with self._lock:
            if self._free > 0 and not self._waiting:
                self._free -= 1
                return True
            mine = threading.Event()
            self._waiting.append(mine)
        while not mine.wait(0.5):
            if stop.is_set():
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
