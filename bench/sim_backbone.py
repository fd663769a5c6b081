"""What backbone mode costs a simulated robot per control step (`python -m robots.sim --perception backbone`).

    python bench/sim_backbone.py [--episodes 20] [--quick] [--out bench/results/sim_backbone.json]

Drives the same policy episodes (the shipped control policy, the fleet's distribution: contracts.policy.worlds's
FIELD_GAPS, eval-split worlds, seeds by robot and episode) off the bus on this one thread, twice: with the
simulator's floor boundary as the policy's features (the default), and with the shipped backbone's boundary
on the camera frame the app grabbed (render -> JPEG -> decode -> backbone). Per mode: wall ms per step of
`SimDrive.step` (everything a robot's step does: physics, the app's tick, its recording), the process's CPU
ms per step (Mesa's llvmpipe renders on threads of its own), and the episodes' outcomes. In backbone mode
also the parts: the camera grab (render + JPEG encode) and the backbone's onnxruntime call (one thread), per
step; the rest of the difference is the JPEG decode and the copy to float.
The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # before bench/, whose sim.py would shadow the sim package

from fleet.benchmark import Clock, emit  # noqa: E402
from robots.app.policy import PolicyRunner  # noqa: E402
from robots.sim.drive import RigPool, SimDrive  # noqa: E402

POLICY = ROOT / "services" / "learner" / "pretrained" / "policy.onnx"
BACKBONE = ROOT / "services" / "perception" / "pretrained" / "backbone.onnx"


class TimedRunner:
    """A PolicyRunner whose `run` is timed (PolicyDriver uses `inputs` and `run`)."""

    def __init__(self, runner: PolicyRunner, clock: Clock, name: str):
        self.inputs, self.path, self.output_names = runner.inputs, runner.path, runner.output_names
        self.run = clock.wrap(name, runner.run)


def drive_mode(backbone: bool, episodes: int, max_duration_s: float) -> dict[str, Any]:
    clock = Clock()
    pool = RigPool()
    if backbone:  # the one rig this drive will take, its camera grab timed
        rig = pool.take(SimDrive("u", "u-r0", 0).plan, camera=True, depth=False)
        assert rig.camera is not None
        rig.camera.grab = clock.wrap("grab", rig.camera.grab)  # type: ignore[method-assign]
        pool.give(rig)
    d = SimDrive("bench", "bench-r0", 0, seed=0, camera=backbone, depth=False, max_duration_s=max_duration_s,
                 pool=pool)
    policy = PolicyRunner(POLICY)
    net = ("perception-shipped", TimedRunner(PolicyRunner(BACKBONE), clock, "backbone")) if backbone else None
    outcomes: collections.Counter[str] = collections.Counter()
    step_s, cpu_s, steps = 0.0, 0.0, 0
    for n in range(episodes):
        assert d.begin("bench", f"bench/c{n}", "control-shipped", "t", lambda: True, policy, net) == []  # type: ignore[arg-type]
        while True:
            t, c = time.perf_counter(), time.process_time()
            driving = d.step()
            step_s += time.perf_counter() - t
            cpu_s += time.process_time() - c
            steps += 1
            if not driving:
                break
        assert d.app is not None
        outcomes[d.app.ep.stop_reason] += 1
        d.review()
    pool.close()
    out = {"episodes": episodes, "steps": steps, "ms_per_step": round(1000 * step_s / steps, 3),
           "cpu_ms_per_step": round(1000 * cpu_s / steps, 3), "outcomes": dict(outcomes)}
    out.update({f"{k}_ms_per_step": round(1000 * v / steps, 3) for k, v in clock.s.items()})
    return out


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    p = argparse.ArgumentParser(prog="bench/sim_backbone.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--max-duration", type=float, default=60.0, help="an episode's timeout, sim seconds")
    p.add_argument("--quick", action="store_true", help="3 episodes of at most 20 sim s")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "sim_backbone.json")
    a = p.parse_args(argv)
    episodes, duration = (3, 20.0) if a.quick else (a.episodes, a.max_duration)
    sim = drive_mode(False, episodes, duration)
    net = drive_mode(True, episodes, duration)
    res = {"sim_boundary": sim, "backbone": net,
           "ms_per_step_sim_boundary": sim["ms_per_step"], "ms_per_step_backbone": net["ms_per_step"],
           "extra_ms_per_step": round(net["ms_per_step"] - sim["ms_per_step"], 3),
           "extra_cpu_ms_per_step": round(net["cpu_ms_per_step"] - sim["cpu_ms_per_step"], 3),
           "command": "python bench/sim_backbone.py " + " ".join(argv if argv is not None else
                                                                 sys.argv[1:])}
    for k, v in res.items():
        if k not in ("sim_boundary", "backbone"):
            print(f"{k}: {v}")
    print(f"sim boundary: {sim}\nbackbone: {net}")
    return emit(res, a.out)


if __name__ == "__main__":
    raise SystemExit(main())
