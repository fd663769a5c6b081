"""Benchmark ProceduralSim: env steps/s against raw mj_step, rendering, vectorised envs.

    python bench/sim.py [--quick] [--out bench/results/sim.json]

Runs on one core (pinned). The env is the default config (goal + 32-column floor boundary + 11
depth rays, 10 Hz control, 5 physics substeps of 0.02 s) driven by the unicycle model toward the
goal through the worlds of its training split. Raw physics is mj_step on the same models from the
same states in the same run, interleaved step by step with the env, so a slower moment of a shared
machine slows both. Every number is the median over repeats (at least 5); `spread` gives the
[min, max] over the repeats. The last line printed is one JSON object.

Keys: env_steps_per_s (stepping only, resets apart), raw_mj_steps_per_s, overhead_ratio (time of
one env step over the time of its physics substeps alone), breakdown_us (per env step: physics;
ray casting, timed as a repeat of the cast on the same state, so with warm caches: a lower bound;
the rest, Python and cold caches), env_steps_per_s_gym_make (the same through gymnasium.make and
its wrappers), episode_steps_per_s (resets included; also with episodes_per_world=10),
reset_ms, render_fps (RGB at 90 x 160), vec_env_steps_per_s (by number of envs, resets included;
also with episodes_per_world=10).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
# Run as a script, this file's folder comes first on sys.path and this file would shadow the
# `sim` package.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]

import gymnasium  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import sim  # noqa: E402
from fleet.benchmark import emit  # noqa: E402
from sim.env import ProceduralSimEnv, SimConfig  # noqa: E402
from sim.render import CameraRenderer  # noqa: E402
from sim.vec import VecProceduralSim  # noqa: E402

REUSE = 10  # episodes_per_world of the "reuse" variants
_perf = time.perf_counter


def _median(values: list[float], spread: dict[str, list[float]] | None = None, key: str = "") -> float:
    if spread is not None:
        spread[key] = [round(float(min(values)), 3), round(float(max(values)), 3)]
    return statistics.median(values)


#: A step whose env or physics time is over this many times its repeat's median was preempted
#: by something else on the machine (that costs ~1-4 ms, the slowest real steps ~0.4 ms): the
#: whole step, env and physics alike, is left out of that repeat. The fraction left out is
#: reported.
OUTLIER = 10.0


def env_vs_raw(
    config: SimConfig, steps: int, repeats: int, spread: dict[str, list[float]] | None = None, prefix: str = ""
) -> dict[str, float]:
    """Env step time against the same physics alone, step by step: the state before each env
    step is saved; after the step the rays are cast again on the state the env observed, then
    mj_step runs the same substeps again from the saved state with the command the env applied,
    on the same model. Resets are not timed."""
    env = ProceduralSimEnv(config, action_mode="residual")
    env.reset(seed=0)
    zero = np.zeros(2, dtype=np.float32)
    kind = mujoco.mjtState.mjSTATE_INTEGRATION
    nsub = config.substeps
    rays = bool({"boundary", "rays"} & set(config.observations))
    t_env, t_ray, t_raw = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    env_rates, raw_rates, ratios, ray_us, phys_us, py_us, left_out = [], [], [], [], [], [], []
    for _ in range(repeats):
        for i in range(steps):
            m, d = env.world.model, env.world.data
            before = np.empty(mujoco.mj_stateSize(m, kind))
            mujoco.mj_getState(m, d, before, kind)
            t0 = _perf()
            _, _, term, trunc, _ = env.step(zero)
            t_env[i] = _perf() - t0
            if rays:
                t0 = _perf()
                env._caster.cast(env.world)
                t_ray[i] = _perf() - t0
            after = np.empty_like(before)
            mujoco.mj_getState(m, d, after, kind)
            ctrl = d.ctrl.copy()
            mujoco.mj_setState(m, d, before, kind)
            d.ctrl[:] = ctrl
            t0 = _perf()
            mujoco.mj_step(m, d, nsub)
            t_raw[i] = _perf() - t0
            mujoco.mj_setState(m, d, after, kind)
            mujoco.mj_forward(m, d)
            if term or trunc:
                env.reset()
        keep = (t_env < OUTLIER * np.median(t_env)) & (t_raw < OUTLIER * np.median(t_raw))
        n = int(keep.sum())
        spent, raw = t_env[keep].sum(), t_raw[keep].sum()
        # The repeated cast is timed apart from the env step and can be preempted on its own.
        cast_ok = keep & (t_ray <= OUTLIER * np.median(t_ray))
        cast = t_ray[cast_ok].mean() * n if rays else 0.0
        env_rates.append(n / spent)
        raw_rates.append(n * nsub / raw)
        ratios.append(spent / raw)
        phys_us.append(1e6 * raw / n)
        ray_us.append(1e6 * cast / n)
        py_us.append(1e6 * (spent - raw - cast) / n)
        left_out.append(1 - n / steps)
    env.close()
    return {
        "env_steps_per_s": _median(env_rates, spread, prefix + "env_steps_per_s"),
        "raw_mj_steps_per_s": _median(raw_rates, spread, prefix + "raw_mj_steps_per_s"),
        "overhead_ratio": _median(ratios, spread, prefix + "overhead_ratio"),
        "breakdown_us": {
            "physics": round(_median(phys_us), 2),
            "rays": round(_median(ray_us), 2),
            "python": round(_median(py_us), 2),
        },
        "outlier_steps_left_out": max(left_out),
    }


def gym_make_rate(steps: int, repeats: int, spread: dict[str, list[float]]) -> float:
    """Stepping through gymnasium.make (order enforcing and passive checker wrappers)."""
    env = gymnasium.make(sim.ENV_ID, action_mode="residual")
    env.reset(seed=0)
    zero = np.zeros(2, dtype=np.float32)
    rates = []
    for _ in range(repeats):
        spent = 0.0
        for _ in range(steps):
            t0 = _perf()
            _, _, term, trunc, _ = env.step(zero)
            spent += _perf() - t0
            if term or trunc:
                env.reset()
        rates.append(steps / spent)
    env.close()
    return _median(rates, spread, "env_steps_per_s_gym_make")


def episode_rate(
    config: SimConfig, steps: int, repeats: int, spread: dict[str, list[float]], key: str
) -> dict[str, float]:
    """Steps per second with the resets counted, and the median reset time."""
    env = ProceduralSimEnv(config, action_mode="residual")
    env.reset(seed=0)
    zero = np.zeros(2, dtype=np.float32)
    rates, resets = [], []
    for _ in range(repeats):
        t_start = _perf()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(zero)
            if term or trunc:
                t0 = _perf()
                env.reset()
                resets.append(_perf() - t0)
        rates.append(steps / (_perf() - t_start))
    env.close()
    return {key: _median(rates, spread, key), "reset_ms": 1e3 * statistics.median(resets)}


def render_fps(frames: int, repeats: int, spread: dict[str, list[float]]) -> dict[str, float]:
    env = ProceduralSimEnv()
    env.reset(seed=0)
    cam = env.config.intrinsics
    r = CameraRenderer(cam.width, cam.height)
    r.rgb(env.world)  # builds the render context
    rgb, seg = [], []
    for _ in range(repeats):
        t0 = _perf()
        for _ in range(frames):
            r.rgb(env.world)
        rgb.append(frames / (_perf() - t0))
        t0 = _perf()
        for _ in range(frames):
            r.depth_floor(env.world)
        seg.append(frames / (_perf() - t0))
    r.close()
    env.close()
    return {
        "render_fps": _median(rgb, spread, "render_fps"),
        "render_depth_seg_fps": _median(seg, spread, "render_depth_seg_fps"),
    }


def vec_rate(n_envs: int, steps: int, repeats: int, spread: dict[str, list[float]], key: str, **overrides) -> float:
    vec = VecProceduralSim(n_envs, action_mode="residual", **overrides)
    vec.reset(seed=0)
    zero = np.zeros((n_envs, 2), dtype=np.float32)
    rates = []
    for _ in range(repeats):
        t0 = _perf()
        for _ in range(steps):
            vec.step(zero)
        rates.append(steps * n_envs / (_perf() - t0))
    vec.close()
    return _median(rates, spread, f"{key}[{n_envs}]")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small run (under 60 s)")
    p.add_argument("--out", type=Path, default=Path("bench/results/sim.json"))
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    steps, repeats = (1000, 7) if args.quick else (5000, 9)
    t_start = _perf()
    cfg = SimConfig()
    setup = {
        "boundary_columns": cfg.boundary_columns,
        "depth_rays": cfg.depth_rays,
        "control_hz": cfg.control_hz,
        "timestep": cfg.physics.timestep,
        "substeps": cfg.substeps,
        "repeats": repeats,
    }
    spread: dict[str, list[float]] = {}
    out: dict[str, object] = {"config": setup}
    out.update(env_vs_raw(cfg, steps, repeats, spread))
    out["overhead_ratio_target_met"] = bool(out["overhead_ratio"] <= 1.5)
    out["env_steps_per_s_gym_make"] = gym_make_rate(steps, repeats, spread)
    for name, variant in (
        ("boundary160", SimConfig(boundary_columns=160)),
        ("goal_only", SimConfig(observations=("goal",))),
    ):
        r = env_vs_raw(variant, steps // 2, 5, spread, f"{name}:")
        out[f"env_steps_per_s_{name}"] = r["env_steps_per_s"]
        out[f"overhead_ratio_{name}"] = r["overhead_ratio"]
    out.update(episode_rate(cfg, steps, 5, spread, "episode_steps_per_s"))
    reuse = episode_rate(SimConfig(episodes_per_world=REUSE), steps, 5, spread, "episode_steps_per_s_reuse")
    out["episode_steps_per_s_reuse"] = reuse["episode_steps_per_s_reuse"]
    out["reset_reuse_ms"] = reuse["reset_ms"]
    out.update(render_fps(100 if args.quick else 500, 5, spread))
    vec_steps = {1: 1000, 8: 150, 64: 30} if args.quick else {1: 5000, 8: 1000, 64: 150}
    out["vec_env_steps_per_s"] = {str(n): vec_rate(n, s, 5, spread, "vec") for n, s in vec_steps.items()}
    out["vec_env_steps_per_s_reuse"] = {
        str(n): vec_rate(n, s, 5, spread, "vec_reuse", episodes_per_world=REUSE) for n, s in vec_steps.items()
    }
    out["spread"] = spread
    out["wall_s"] = _perf() - t_start
    for k, v in out.items():
        print(f"{k}: {v}", file=sys.stderr)

    def rounded(v: object) -> object:
        if isinstance(v, float):
            return round(v, 3)
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items()}
        return v

    result = {k: rounded(v) for k, v in out.items()}
    return emit(result, args.out)


if __name__ == "__main__":
    sys.exit(main())
