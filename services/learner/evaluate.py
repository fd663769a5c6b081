"""Evaluation on simulated environments never seen in training (the eval split of sim.envspec).

Metrics of the paper plus SPL (success weighted by path length, Anderson et al. 2018):
  success_rate     episodes that reach the goal (within the env's goal radius, no collision)
  goal_distance_m  mean distance to the goal at the last step
  collision_rate   episodes ended by a bump (rear_collision_rate: by the rear bumper, driving
                   backwards, blind: the camera looks ahead)
  spl              mean of success * shortest / max(driven, shortest), the shortest path planned
                   on the world's occupancy grid (sim.envspec.plan_path)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contracts.policy.observations import History, ObsSpec
from contracts.policy.waypoints import WaypointConfig, Waypoints
from services.learner import rewards as R
from services.learner.transitions import SIM_REASONS
from sim.env import DETOUR, ProceduralSimEnv, SimConfig
from sim.envspec import EnvSpec, Ranges, occupancy, shortest_path_length

#: Evaluation worlds: the sim's default rooms (1 to 4, with doors) with at least one obstacle per room.
EVAL_RANGES = Ranges(obstacles_per_room=(1, 4))
METRICS = ("success_rate", "goal_distance_m", "collision_rate", "spl")

Policy = Callable[[np.ndarray], np.ndarray]  # obs [N, obs_dim] -> wheels [N, 2] in [-1, 1]


@dataclass(frozen=True)
class Trace:
    """Where one episode went: for a person to look at (`plot_failures`)."""

    seed: int
    reason: str  # the sim's: goal | collision | timeout
    rear: bool  # a collision on the rear bumper
    trajectory: np.ndarray  # [T, 2] m, world frame
    world: EnvSpec


def sim_config(spec: ObsSpec, ranges: Ranges = EVAL_RANGES, **overrides: object) -> SimConfig:
    """The env a policy of this observation spec drives in (wheel commands)."""
    sizes = {"boundary_columns": spec.features} if spec.kind == "boundary" else {"depth_rays": spec.features}
    return SimConfig(ranges=ranges, action_mode="wheels", observations=spec.sim_observations(), **sizes, **overrides)  # type: ignore[arg-type]


def _length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def guide_of(env: ProceduralSimEnv, config: WaypointConfig) -> Waypoints:
    """The waypoints of the env's current episode, mapped from what its robot sees."""
    w = env.world_spec
    return Waypoints(w.start[:2], w.goal, env.boundary_columns, env.config.intrinsics, config)


def run_episode(env: ProceduralSimEnv, policy: Policy, spec: ObsSpec, world_seed: int,
                traces: list[Trace] | None = None, waypoints: WaypointConfig | None = None) -> dict[str, float]:
    """One episode; with `waypoints` the policy sees its goal features toward the robot's own
    waypoints (contracts.policy.waypoints), the metrics stay the goal's."""
    # seeded too, so that the noise of the sim's gaps is the same for every policy: comparisons are paired
    obs_dict, _ = env.reset(seed=world_seed, options={"world_seed": world_seed})
    guide = None
    if waypoints is not None:
        spec.guided(True)  # refuses a policy that does not see the floor boundary the waypoints map
        guide = guide_of(env, waypoints)

    def frame(od: dict[str, np.ndarray]) -> np.ndarray:
        if guide is not None:
            od = {**od, "goal": guide.goal_features(env.pose_estimate, od["boundary"], env.tracking)}
        return spec.sim_frame(od)[None]

    history = History(spec)
    obs = history.reset(frame(obs_dict))
    dist = [float(obs_dict["goal"][0])]
    while True:
        wheels = np.asarray(policy(obs), np.float32)[0]
        if guide is not None:
            wheels = guide.wheels(wheels)
        obs_dict, _, terminated, truncated, info = env.step(wheels)
        dist.append(float(obs_dict["goal"][0]))
        if terminated or truncated:
            break
        obs = history.push(frame(obs_dict))
    out = outcome(env, info["reason"], float(obs_dict["goal"][0]))
    if traces is not None:
        traces.append(Trace(world_seed, info["reason"], bool(out["rear_collision"]), env.trajectory().copy(),
                            env.world_spec))
    return {**out, "return": float(R.rewards(np.asarray(dist), SIM_REASONS[info["reason"]]).sum())}


def outcome(env: ProceduralSimEnv, reason: str, goal_distance: float) -> dict[str, float]:
    """The metrics of the episode `env` has just ended (its info["reason"]), whatever drove it."""
    world = env.world_spec
    success = reason == "goal"
    shortest = shortest_path_length(world)
    driven = _length(env.trajectory())
    return {
        "success": float(success),
        "goal_distance_m": goal_distance,
        "collision": float(reason == "collision"),
        "rear_collision": float(reason == "collision" and env.telemetry().bump_back),
        "spl": float(success) * shortest / max(driven, shortest, 1e-9),
        # the way to the goal is a detour (sim.env.DETOUR): where a reactive policy fails most
        "detour": float(shortest >= DETOUR * math.dist(world.start[:2], world.goal)),
        "steps": float(len(env.trajectory()) - 1),
    }


#: Called with each episode's metrics as it ends: a progress bar's update, for one.
OnEpisode = Callable[[dict[str, float]], object]


def reported(episode: dict[str, float], on_episode: OnEpisode | None) -> dict[str, float]:
    """`episode`, told to `on_episode` first where there is one (the episode loops' progress hook)."""
    if on_episode is not None:
        on_episode(episode)
    return episode


def episodes(policy: Policy, spec: ObsSpec, seeds: list[int], ranges: Ranges = EVAL_RANGES,
             traces: list[Trace] | None = None, waypoints: WaypointConfig | None = None,
             on_episode: OnEpisode | None = None, **overrides: object) -> list[dict[str, float]]:
    """One episode per world seed, each as `run_episode` gives it (and its Trace appended to
    `traces` when given, and told to `on_episode` as it ends); `overrides`: SimConfig fields (e.g. gaps)."""
    env = ProceduralSimEnv(sim_config(spec, ranges, **overrides))
    try:
        return [reported(run_episode(env, policy, spec, s, traces, waypoints), on_episode) for s in seeds]
    finally:
        env.close()


def summary(eps: list[dict[str, float]]) -> dict[str, float]:
    """The metrics of a list of `episodes`."""
    mean = {k: float(np.mean([e[k] for e in eps])) for k in eps[0]}
    return {
        "success_rate": mean["success"],
        "goal_distance_m": mean["goal_distance_m"],
        "collision_rate": mean["collision"],
        "rear_collision_rate": mean["rear_collision"],
        "spl": mean["spl"],
        "return": mean["return"],  # the learner's reward (services.learner.rewards), per episode
        "episodes": len(eps),
        "detour_share": mean["detour"],
        # the success rate where the way to the goal is straight and where it is a detour (each
        # only where there are such episodes: figures are numbers, for the registry too)
        **{f"success_{way}": float(np.mean(hits)) for way, hits in _by_way(eps).items() if hits},
    }


def _by_way(eps: list[dict[str, float]]) -> dict[str, list[float]]:
    return {way: [e["success"] for e in eps if e["detour"] == float(way == "detour")] for way in ("straight", "detour")}


def sign_test(wins: int, losses: int) -> float:
    """One-sided sign test: the probability of at least `wins` wins among the `wins + losses`
    worlds that two policies decide differently, were they equally good (1.0 with none)."""
    n = wins + losses
    return sum(math.comb(n, k) for k in range(wins, n + 1)) / 2**n


def paired(new: Sequence[float], base: Sequence[float]) -> dict[str, float]:
    """`new` against `base` on the same worlds (successes, 1 or 0 per world, in the same order):
    the worlds only `new` wins, those only `base` wins, and the sign test's p that `new` is better."""
    if len(new) != len(base):
        raise ValueError(f"paired: {len(new)} and {len(base)} episodes; compare on the same worlds")
    wins = sum(bool(n) and not bool(b) for n, b in zip(new, base, strict=True))
    losses = sum(bool(b) and not bool(n) for n, b in zip(new, base, strict=True))
    return {"wins": wins, "losses": losses, "p_better": sign_test(wins, losses)}


def evaluate(policy: Policy, spec: ObsSpec, seeds: list[int], ranges: Ranges = EVAL_RANGES,
             **overrides: object) -> dict[str, float]:
    """The metrics over one episode per world seed; `overrides`: SimConfig fields (e.g. gaps)."""
    return summary(episodes(policy, spec, seeds, ranges, **overrides))


def plot(results: dict[str, dict[str, float]], out: Path, title: str = "") -> Path:
    """Bar chart of the four metrics, one bar per policy; `title`: what they were measured on."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.2 * len(METRICS), 3.2))
    names = list(results)
    for ax, m in zip(axes, METRICS, strict=True):
        vals = [results[n][m] for n in names]
        ax.bar(names, vals, color=["#888888", "#4c72b0", "#dd8452", "#55a868"][: len(names)])
        ax.set_title(m)
        if m != "goal_distance_m":
            ax.set_ylim(0, 1)
        ax.tick_params(axis="x", rotation=30)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.92) if title else (0, 0, 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_failures(traces: list[Trace], out: Path, title: str, most: int = 30) -> int:
    """The episodes that did not reach the goal (up to `most`), each from above: the world's free
    space for the robot (white; grey is within a robot radius of a solid), the path driven (start o,
    end x), the goal (*) and how it ended. Returns how many failed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    failed = [t for t in traces if t.reason != "goal"]
    shown = failed[:most]
    cols = min(5, max(1, len(shown)))
    rows = max(1, math.ceil(len(shown) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows + 0.4), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, t in zip(axes.ravel(), shown, strict=False):
        grid = occupancy(t.world)
        h, w = grid.free.shape
        ax.imshow(grid.free, origin="lower", cmap="gray", vmin=-1, vmax=1,
                  extent=(grid.x0, grid.x0 + w * grid.res, grid.y0, grid.y0 + h * grid.res))
        ax.plot(t.trajectory[:, 0], t.trajectory[:, 1], color="#4c72b0", lw=1.5)
        ax.plot(*t.trajectory[0], "o", color="#55a868")
        ax.plot(*t.trajectory[-1], "x", color="#c44e52", ms=8, mew=2)
        ax.plot(*t.world.goal, "*", color="#dd8452", ms=12)
        how = "rear collision" if t.rear else t.reason
        ax.set_title(f"world {t.seed}: {how}", fontsize=9)
    fig.suptitle(f"{title}: {len(failed)} of {len(traces)} episodes failed"
                 + (f" (the first {most} shown)" if len(failed) > most else ""))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return len(failed)


def table(results: dict[str, dict[str, float]]) -> str:
    width = max(22, *(len(name) + 2 for name in results))
    rows = [f"{'policy':<{width}}" + "".join(f"{m:>17}" for m in METRICS)]
    for name, r in results.items():
        rows.append(f"{name:<{width}}" + "".join(f"{r[m]:>17.3f}" for m in METRICS))
    first = next(iter(results.values()))
    if "detour_share" in first:
        detours = round(first["detour_share"] * first["episodes"])
        rows.append(f"\nsuccess where the goal is in straight reach ({first['episodes'] - detours} worlds) / "
                    f"a detour away ({detours}; the shortest path >= {DETOUR} x the straight line):")
        for name, r in results.items():
            rows.append(f"  {name:<{width}}{_rate(r.get('success_straight'))} / {_rate(r.get('success_detour'))}")
    return "\n".join(rows)


def _rate(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"

