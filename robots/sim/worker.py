"""The simulated worker: the app's Operator, as the paper's crowd workers drove.

Teleop: the worker sees the robot (the sim's true pose), knows a short way around the obstacles
(sim.envspec.plan_path) and steers along it by pure pursuit, with a heading error that wanders, a speed
that varies, and now and then a short hesitation. Policy mode: the worker holds the dead-man button and
lets the policy drive. Either way the worker presses stop at the goal, and gives up (stop) when the robot
has made no progress for a while.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robots.app.episode import OperatorInput
from robots.sim.adapters import SimBody
from sim.envspec import EnvSpec, plan_path

STOP_AT_GOAL_M = 0.2  # a worker sees the robot there
STUCK_S = 15.0  # no 0.2 m of progress toward the goal in this long: the worker gives up


@dataclass(frozen=True)
class Style:
    """One worker's driving, drawn per episode: speed, look-ahead, noise, hesitations."""

    speed: float  # wheel command on a straight
    lookahead_m: float
    heading_noise: float  # rad, std of the wandering heading error
    hesitate_per_s: float  # expected hesitations per second
    hesitate_s: tuple[float, float] = (0.3, 1.2)

    @staticmethod
    def draw(rng: np.random.Generator) -> Style:
        return Style(speed=float(rng.uniform(0.45, 0.7)), lookahead_m=float(rng.uniform(0.3, 0.45)),
                     heading_noise=float(rng.uniform(0.03, 0.12)), hesitate_per_s=float(rng.uniform(0.0, 0.05)))


class SimWorker:
    def __init__(self, body: SimBody, dt_s: float = 0.1):
        self.body = body
        self.rng = np.random.default_rng(0)  # each episode brings its own (plan)
        self.dt_s = dt_s
        self.mode = "teleop"
        self.path: np.ndarray = np.zeros((0, 2))
        self.goal = (0.0, 0.0)
        self.style = Style.draw(self.rng)
        self.stopped_at_goal = False
        self._i = 0  # the path point reached so far
        self._noise = 0.0
        self._hesitate = 0.0
        self._best = math.inf
        self._best_t = 0.0
        self._t = 0.0

    def plan(self, spec: EnvSpec, mode: str, rng: np.random.Generator) -> None:
        """A new episode in `spec` (its start and goal); mode teleop or policy; the episode's own RNG."""
        self.rng = rng
        self.mode = mode
        self.goal = spec.goal
        self.path = np.asarray(plan_path(spec)) if mode == "teleop" else np.zeros((0, 2))
        self.style = Style.draw(self.rng)
        self.stopped_at_goal = False
        self._i, self._noise, self._hesitate, self._t = 0, 0.0, 0.0, 0.0
        self._best, self._best_t = math.inf, 0.0

    def read(self, now_ns: int) -> OperatorInput:
        t = self.body.telemetry
        if t is None:
            return OperatorInput()
        x, y, yaw = t.pose
        self._t += self.dt_s
        dist = math.hypot(self.goal[0] - x, self.goal[1] - y)
        if dist < self._best - 0.2:
            self._best, self._best_t = dist, self._t
        if dist < STOP_AT_GOAL_M:
            self.stopped_at_goal = True
            return OperatorInput(deadman=False, stop=True)
        if self._t - self._best_t > STUCK_S:
            return OperatorInput(deadman=False, stop=True)
        if self.mode == "policy":
            return OperatorInput(deadman=True)
        left, right = self._pursue(x, y, yaw, dist)
        return OperatorInput(left=left, right=right)

    def _pursue(self, x: float, y: float, yaw: float, dist: float) -> tuple[float, float]:
        s, rng = self.style, self.rng
        if self._hesitate > 0:
            self._hesitate -= self.dt_s
            return 0.0, 0.0
        if rng.random() < s.hesitate_per_s * self.dt_s:
            self._hesitate = float(rng.uniform(*s.hesitate_s))
        # Pure pursuit: the first path point at least the look-ahead away, past the nearest one reached.
        p = self.path
        near = self._i + int(np.argmin(np.hypot(p[self._i:, 0] - x, p[self._i:, 1] - y)))
        self._i = near
        ahead = np.nonzero(np.hypot(p[near:, 0] - x, p[near:, 1] - y) >= s.lookahead_m)[0]
        tx, ty = p[near + ahead[0]] if ahead.size else self.goal
        # A wandering heading error (an Ornstein-Uhlenbeck process, ~1 s memory), as a hand on a stick.
        self._noise += -self._noise * self.dt_s + s.heading_noise * math.sqrt(2 * self.dt_s) * rng.normal()
        alpha = math.remainder(math.atan2(ty - y, tx - x) - yaw + self._noise, math.tau)
        if abs(alpha) > 0.9:  # far off the path's direction: turn on the spot first
            turn = 0.5 * math.copysign(1.0, alpha)
            return -turn, turn
        v = s.speed * min(1.0, max(0.45, dist / 0.8)) * (1.0 + 0.05 * rng.normal()) * math.cos(alpha)
        w = 1.2 * alpha
        return float(np.clip(v - w * 0.5, -1, 1)), float(np.clip(v + w * 0.5, -1, 1))
