"""Benchmark ProceduralSim: env steps/s against raw mj_step, rendering, vectorised envs.

    python bench/sim.py [--quick]

Runs on one core (pinned). The env is the default config (goal + 32-column floor boundary + 11
depth rays, 10 Hz control, 5 physics substeps of 0.02 s) driven by the unicycle model toward the
goal. Step times exclude resets (a reset builds a new world; its median is reported apart).
Raw physics is mj_step on the same worlds in the same run. Numbers are medians over repeats.
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
# Run as a script, this file's folder comes first on sys.path and this file would shadow the
# `sim` package.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.env import ProceduralSimEnv, SimConfig  # noqa: E402
from sim.render import CameraRenderer  # noqa: E402
from sim.vec import VecProceduralSim  # noqa: E402


def env_vs_raw(config: SimConfig, steps: int, repeats: int) -> dict[str, float]:
    """Median env step time, and the time of the same physics substeps alone: every step's
    state is saved, and mj_step is timed again from each saved state, on the same model."""
    env = ProceduralSimEnv(config, action_mode="residual")
    env.reset(seed=0)
    zero = np.zeros(2, dtype=np.float32)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    env_rates, raw_rates, ratios, resets = [], [], [], []
    nsub = config.substeps
    for _ in range(repeats):
        spent, n = 0.0, 0
        raw = 0.0
        while n < steps:
            m, d = env.world.model, env.world.data
            state = np.empty(mujoco.mj_stateSize(m, spec))
            mujoco.mj_getState(m, d, state, spec)
            t0 = time.perf_counter()
            _, _, term, trunc, _ = env.step(zero)
            spent += time.perf_counter() - t0
            n += 1
            after = np.empty_like(state)
            mujoco.mj_getState(m, d, after, spec)
            ctrl = d.ctrl.copy()
            # Same substeps again from the saved state, with the command the env applied.
            mujoco.mj_setState(m, d, state, spec)
            d.ctrl[:] = ctrl
            t0 = time.perf_counter()
            mujoco.mj_step(m, d, nsub)
            raw += time.perf_counter() - t0
            mujoco.mj_setState(m, d, after, spec)
            mujoco.mj_forward(m, d)
            if term or trunc:
                t0 = time.perf_counter()
                env.reset()
                resets.append(time.perf_counter() - t0)
        env_rates.append(n / spent)
        raw_rates.append(n * nsub / raw)
        ratios.append(spent / raw)
    env.close()
    return {
        "env_steps_per_s": statistics.median(env_rates),
        "raw_mj_steps_per_s": statistics.median(raw_rates),
        "overhead_ratio": statistics.median(ratios),
        "reset_ms": 1e3 * statistics.median(resets) if resets else float("nan"),
    }


def render_fps(frames: int, repeats: int) -> dict[str, float]:
    env = ProceduralSimEnv()
    env.reset(seed=0)
    cam = env.config.intrinsics
    r = CameraRenderer(cam.width, cam.height)
    r.rgb(env.world)  # builds the render context
    rgb, seg = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(frames):
            r.rgb(env.world)
        rgb.append(frames / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for _ in range(frames):
            r.depth_floor(env.world)
        seg.append(frames / (time.perf_counter() - t0))
    r.close()
    return {"render_fps": statistics.median(rgb), "render_depth_seg_fps": statistics.median(seg)}


def vec_rate(n_envs: int, steps: int, repeats: int) -> float:
    vec = VecProceduralSim(n_envs, action_mode="residual")
    vec.reset(seed=0)
    zero = np.zeros((n_envs, 2), dtype=np.float32)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            vec.step(zero)
        rates.append(steps * n_envs / (time.perf_counter() - t0))
    vec.close()
    return statistics.median(rates)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small run (under 60 s)")
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    steps, repeats = (2000, 5) if args.quick else (10000, 7)
    t_start = time.perf_counter()
    cfg = SimConfig()
    setup = {
        "boundary_columns": cfg.boundary_columns,
        "depth_rays": cfg.depth_rays,
        "control_hz": cfg.control_hz,
        "timestep": cfg.physics.timestep,
        "substeps": cfg.substeps,
    }
    out: dict[str, object] = {"config": setup}
    out.update(env_vs_raw(cfg, steps, repeats))
    full = env_vs_raw(SimConfig(boundary_columns=160), steps // 2, 3)
    out["env_steps_per_s_boundary160"] = full["env_steps_per_s"]
    out["overhead_ratio_boundary160"] = full["overhead_ratio"]
    goal_only = env_vs_raw(SimConfig(observations=("goal",)), steps // 2, 3)
    out["env_steps_per_s_goal_only"] = goal_only["env_steps_per_s"]
    out["overhead_ratio_goal_only"] = goal_only["overhead_ratio"]
    out.update(render_fps(100 if args.quick else 500, 3))
    vec_steps = {1: 1000, 8: 200, 64: 30} if args.quick else {1: 5000, 8: 1000, 64: 150}
    out["vec_env_steps_per_s"] = {str(n): vec_rate(n, s, 3) for n, s in vec_steps.items()}
    out["wall_s"] = time.perf_counter() - t_start
    for k, v in out.items():
        print(f"{k}: {v}", file=sys.stderr)
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in out.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
