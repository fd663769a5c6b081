"""The waypoint guide's cost, measured: what driving toward the robot's own waypoints adds to an episode.

    python bench/waypoints.py [--quick] [--worlds N] [--rounds R] [--out bench/results/waypoints.json]

The shipped policy drives toward waypoints (contracts.policy.waypoints), so every evaluation of it,
the online learner's held-out one included, pays for the map and the plan at each frame. Per round,
the shipped policy drives the same N worlds of the fleet's held-out distribution (its robots) toward
its waypoints, the time inside the guide (`Waypoints.goal_features` and `.wheels`) counted, and
then straight at the goal: the baseline, an episode's frame without the guide (the episodes differ,
so the two are compared per frame). Medians over rounds:
- guide_ms_per_frame: the guide's time per frame;
- guided_ms_per_frame, straight_ms_per_frame: a whole frame (sim, policy, guide), each way, and
  guided_over_straight, their ratio; guide_share: the guide's part of a guided frame;
- guided_episodes_per_s.
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # before bench/, whose sim.py would shadow sim

from contracts.policy.waypoints import WaypointConfig, Waypoints
from contracts.policy.worlds import WorldPlan
from fleet.benchmark import Clock, emit
from services.learner import SHIPPED
from services.learner import evaluate as E
from services.learner.export import OnnxPolicy
from services.learner.online import OnlineConfig
from sim.envspec import split_seeds


class GuideClock(Clock):
    """The time spent in the guide's per-frame calls (`seconds`), and the frames it guided."""

    def __enter__(self) -> GuideClock:
        self._features, self._wheels = Waypoints.goal_features, Waypoints.wheels
        Waypoints.goal_features = self.wrap("features", self._features)  # type: ignore[method-assign]
        Waypoints.wheels = self.wrap("wheels", self._wheels)  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        Waypoints.goal_features, Waypoints.wheels = self._features, self._wheels  # type: ignore[method-assign]

    @property
    def seconds(self) -> float:
        return self.s["features"] + self.s["wheels"]

    @property
    def frames(self) -> int:
        return self.calls["features"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench/waypoints.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="10 worlds, 3 rounds")
    p.add_argument("--worlds", type=int, default=40)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--out", type=Path, default=Path("bench/results/waypoints.json"))
    a = p.parse_args(argv)
    worlds, rounds = (10, 3) if a.quick else (a.worlds, a.rounds)
    policy = OnnxPolicy(SHIPPED["ours"])
    plan = WorldPlan()
    seeds = split_seeds("eval", worlds, first=OnlineConfig().eval_first)
    E.episodes(policy, policy.spec, seeds[:1], plan.ranges, waypoints=WaypointConfig(), gaps=plan.gaps)  # warm
    guide, guided, straight, eps_per_s = [], [], [], []
    for r in range(rounds):
        with GuideClock() as clock:
            t = time.perf_counter()
            E.episodes(policy, policy.spec, seeds, plan.ranges, waypoints=WaypointConfig(), gaps=plan.gaps)
            wall = time.perf_counter() - t
        guide.append(1e3 * clock.seconds / clock.frames)
        guided.append(1e3 * wall / clock.frames)
        eps_per_s.append(worlds / wall)
        t = time.perf_counter()
        eps = E.episodes(policy, policy.spec, seeds, plan.ranges, gaps=plan.gaps)
        straight.append(1e3 * (time.perf_counter() - t) / sum(e["steps"] + 1 for e in eps))
        print(f"round {r + 1}/{rounds}: guided {guided[-1]:.2f} ms/frame ({guide[-1]:.2f} in the guide), "
              f"straight {straight[-1]:.2f} ms/frame", file=sys.stderr)
    med = {k: statistics.median(v) for k, v in
           {"guide": guide, "guided": guided, "straight": straight, "eps": eps_per_s}.items()}
    result = {"worlds": worlds, "rounds": rounds, "guide_ms_per_frame": round(med["guide"], 3),
              "guided_ms_per_frame": round(med["guided"], 3), "straight_ms_per_frame": round(med["straight"], 3),
              "guided_over_straight": round(med["guided"] / med["straight"], 3),
              "guide_share": round(med["guide"] / med["guided"], 3), "guided_episodes_per_s": round(med["eps"], 2)}
    return emit(result, a.out)


if __name__ == "__main__":
    sys.exit(main())
