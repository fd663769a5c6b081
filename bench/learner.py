"""SAC gradient updates per second on the CPU, ours beside stable-baselines3's SAC, in one run.

    python bench/learner.py [--quick] [--threads T] [--out bench/results/learner.json]

Both at the same sizes: observation 170 (history 5 x [goal distance, angle, 32 boundary points]),
action 2, batch 256, actor and twin critics of 256-256, Adam; both on `--threads` torch threads.
Only the gradient updates are timed: ours `SAC.update` on batches drawn from its replay buffer,
SB3's `model.train(gradient_steps=K, batch_size=256)` after filling its buffer. Ours is timed in
fp32 and with bf16 matmuls (`SACConfig.bf16`, the setting pretraining uses); `sac_updates_per_s`
is the latter. The rounds alternate between the three so that the machine's load (it is shared)
falls on all alike; figures are medians over rounds, with their spread.

The roofline: an update's matmul FLOPs (`SAC.update_flops`, nearly all of its arithmetic) over the
rate this machine multiplies fp32 matrices of the update's largest shape ([2 x 256, 256] by
[256, 256], timed in the same rounds) give the most updates per second any implementation of
this update could reach here (`roofline_updates_per_s`), and so the highest ratio to SB3 this CPU
allows (`roofline_ratio_vs_sb3`).

Also reported, not measured here: the wall time of the run that made the shipped pretrained
policy and its success rate on the eval split (services/learner/pretrained/meta.json).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from fleet.benchmark import emit
from services.learner.replay import ReplayBuffer
from services.learner.sac import SAC, SACConfig
from services.learner.transitions import Transitions

OBS_DIM, ACT_DIM, BATCH = 170, 2, 256
META = Path(__file__).resolve().parent.parent / "services" / "learner" / "pretrained" / "meta.json"


def random_transitions(n: int, rng: np.random.Generator) -> Transitions:
    f = np.float32
    obs, next_obs = rng.standard_normal((n, OBS_DIM), f), rng.standard_normal((n, OBS_DIM), f)
    act = rng.uniform(-1, 1, (n, ACT_DIM)).astype(f)
    discount = np.where(rng.random(n) < 0.05, 0.0, 0.99).astype(f)  # 5 % of them end the task
    return Transitions(obs, act, rng.standard_normal(n, f), next_obs, discount)


def ours(bf16: bool, rng: np.random.Generator) -> tuple[SAC, ReplayBuffer]:
    buf = ReplayBuffer(10_000, OBS_DIM)
    buf.add(random_transitions(10_000, rng))
    return SAC(OBS_DIM, SACConfig(hidden=256, batch_size=BATCH, bf16=bf16)), buf


def timed(fn: Callable[[], object], k: int) -> tuple[float, float]:
    """k / wall seconds and k / CPU seconds of this process for fn()."""
    w, c = time.perf_counter(), time.process_time()
    fn()
    return k / (time.perf_counter() - w), k / (time.process_time() - c)


def time_ours(sac: SAC, buf: ReplayBuffer, k: int) -> tuple[float, float]:
    def run() -> None:
        for _ in range(k):
            sac.update(*buf.sample(BATCH))

    return timed(run, k)


def time_matmul(k: int) -> float:
    """GFLOP/s of k fp32 matmuls of the update's largest shape."""
    x, w = torch.randn(2 * BATCH, 256), torch.randn(256, 256)
    w_s = time.perf_counter()
    for _ in range(k):
        torch.mm(x, w)
    return k * 2 * x.shape[0] * 256 * 256 / (time.perf_counter() - w_s) / 1e9


def sb3(rng: np.random.Generator):  # a stable_baselines3.SAC (an optional dependency: not in the signature)
    import gymnasium as gym
    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3.common.logger import configure

    class Dummy(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (ACT_DIM,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(OBS_DIM, np.float32), {}

        def step(self, action):
            return np.zeros(OBS_DIM, np.float32), 0.0, False, False, {}

    model = SB3SAC("MlpPolicy", Dummy(), batch_size=BATCH, buffer_size=10_000, learning_starts=0, device="cpu",
                   policy_kwargs={"net_arch": [256, 256]}, seed=0)
    model.set_logger(configure(None, []))
    t = random_transitions(10_000, rng)
    for i in range(10_000):
        model.replay_buffer.add(t.obs[i : i + 1], t.next_obs[i : i + 1], t.action[i : i + 1], t.reward[i : i + 1],
                                t.discount[i : i + 1] == 0, [{}])
    return model


def time_sb3(model, k: int) -> tuple[float, float]:  # model: a stable_baselines3.SAC
    return timed(lambda: model.train(gradient_steps=k, batch_size=BATCH), k)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer, shorter rounds (well under 60 s)")
    p.add_argument("--threads", type=int, default=1, help="torch threads for both (default 1: the machine is shared)")
    p.add_argument("--out", type=Path, default=Path("bench/results/learner.json"))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    rounds, k = (5, 40) if args.quick else (9, 150)
    fp32, bf16, base = ours(False, rng), ours(True, rng), sb3(rng)
    runs: dict[str, list[float]] = {"ours_fp32": [], "ours_bf16": [], "sb3": []}
    cpu: dict[str, list[float]] = {n: [] for n in runs}
    matmul: list[float] = []
    # warm-up: first calls allocate and pick kernels
    time_ours(*fp32, 5)
    time_ours(*bf16, 5)
    time_sb3(base, 5)
    time_matmul(20)
    for _ in range(rounds):
        matmul.append(time_matmul(10 * k))
        for name, (w, c) in (("ours_fp32", time_ours(*fp32, k)), ("ours_bf16", time_ours(*bf16, k)),
                             ("sb3", time_sb3(base, k))):
            runs[name].append(w)
            cpu[name].append(c)
    med = {n: statistics.median(v) for n, v in runs.items()}
    med_cpu = {n: statistics.median(v) for n, v in cpu.items()}
    print(f"{'SAC updates/s (batch 256, 256-256, CPU)':<40}{'median':>10}{'min':>10}{'max':>10}{'per CPU s':>12}")
    for n, v in runs.items():
        print(f"{n:<40}{med[n]:>10.1f}{min(v):>10.1f}{max(v):>10.1f}{med_cpu[n]:>12.1f}")
    flops, gflops = fp32[0].update_flops(), statistics.median(matmul)
    roofline = gflops * 1e9 / flops
    print(f"roofline: {flops / 1e6:.0f} MFLOP of matmuls per update at this machine's {gflops:.1f} GFLOP/s: "
          f"at most {roofline:.1f} updates/s, {roofline / med['sb3']:.2f}x SB3; ours reach "
          f"{med['ours_fp32'] / roofline:.0%} of it")
    result = {
        "sac_updates_per_s": round(med["ours_bf16"], 1),
        "sac_fp32_updates_per_s": round(med["ours_fp32"], 1),
        "sb3_updates_per_s": round(med["sb3"], 1),
        "ratio_vs_sb3": round(med["ours_bf16"] / med["sb3"], 2),
        "ratio_fp32_vs_sb3": round(med["ours_fp32"] / med["sb3"], 2),
        "spread": {n: [round(min(v), 1), round(max(v), 1)] for n, v in runs.items()},
        # per second of this process's CPU time: what the update costs, whatever else the shared
        # machine runs meanwhile (wall time stretches when other processes take the core)
        "sac_updates_per_cpu_s": round(med_cpu["ours_bf16"], 1),
        "sb3_updates_per_cpu_s": round(med_cpu["sb3"], 1),
        "ratio_vs_sb3_cpu": round(med_cpu["ours_bf16"] / med_cpu["sb3"], 2),
        "update_mflop": round(flops / 1e6, 1),
        "matmul_gflops": round(gflops, 1),
        "roofline_updates_per_s": round(roofline, 1),
        "roofline_ratio_vs_sb3": round(roofline / med["sb3"], 2),
        "fraction_of_roofline": round(med["ours_fp32"] / roofline, 2),
        "threads": args.threads,
        "rounds": rounds,
        "updates_per_round": k,
    }
    if META.exists():
        meta = json.loads(META.read_text())
        result["pretrain_wall_s"] = meta.get("wall_s_with_init", meta["wall_s"])  # all of its pretraining
        result["pretrain_steps"] = meta["steps"]
        result["pretrain_eval_success_rate"] = meta["eval"]["success_rate"]
    return emit(result, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
