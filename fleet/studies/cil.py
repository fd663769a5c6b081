"""CIL-PilotNet: goal-conditioned imitation learning, the paper's behaviour-cloning baseline.

    python -m fleet.studies.cil --episodes 100 --epochs 8 --seed 0 --out data/runs/cil

The network (Bojarski et al. 2016's PilotNet convolutions, Codevilla et al. 2018's conditioning):
the 90 x 160 camera image through five convolutions (24, 36, 48 of 5 x 5 stride 2; 64, 64 of
3 x 3), flattened, an MLP 100 -> 50 -> 10 -> 2 whose second layer takes the goal vector joined to
the first layer's output (paper, supplementary: "concatenating it with the second layer of the
MLP"), tanh: the wheel commands (left, right) in [-1, 1].

The data are teleop recordings, the fleet's own format (bus/recording.py): driven here off the
bus by the sim robots' code (robots.sim.drive.SimDrive with the simulated crowd worker, its
wandering heading and hesitations, in train-split worlds with the field's noisy actuation and
tracking), or any recordings read from the gateway. Per control step: the latest camera frame,
the goal as (distance clipped to 5 m, angle) from the recorded pose and goal, and the recorded
wheel commands; steps where the robot was given no command (a hesitation) are dropped, as the paper
drops frames without a control signal. MSE, Adam; the epoch with the best validation loss (whole
episodes held back) is kept. Evaluated in fleet.studies.stack's suite: the same eval-split
worlds, the camera rendered at each step.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from bus.recording import messages
from contracts.labels import decode_jpeg
from contracts.policy.observations import MAX_GOAL_DISTANCE
from fleet.studies import stack
from services.perception.dataset import HEIGHT, WIDTH
from services.perception.fit import fit


class CILPilotNet(nn.Module):
    """image [n, 3, 90, 160] in [0, 1], goal [n, 2] (distance m, angle rad) -> wheels [n, 2] in [-1, 1]."""

    def __init__(self) -> None:
        super().__init__()
        c = [3, 24, 36, 48, 64, 64]
        k = [5, 5, 5, 3, 3]
        s = [2, 2, 2, 1, 1]
        layers: list[nn.Module] = []
        for i in range(5):
            layers += [nn.Conv2d(c[i], c[i + 1], k[i], stride=s[i]), nn.ELU()]
        self.features = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n = self.features(torch.zeros(1, 3, HEIGHT, WIDTH)).shape[1]
        self.fc1 = nn.Sequential(nn.Dropout(0.2), nn.Linear(n, 100), nn.ELU())
        self.fc2 = nn.Sequential(nn.Linear(100 + 3, 50), nn.ELU())  # the goal joins the second layer
        self.head = nn.Sequential(nn.Linear(50, 10), nn.ELU(), nn.Linear(10, 2), nn.Tanh())

    def forward(self, image: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        x = self.fc1(self.features(image - 0.5))
        d, a = goal[:, :1] / MAX_GOAL_DISTANCE, goal[:, 1:2]
        g = torch.cat([d, torch.sin(a), torch.cos(a)], 1)  # the angle as sin/cos: no jump at +-pi
        return self.head(self.fc2(torch.cat([x, g], 1)))


@dataclass
class Demos:
    rgb: np.ndarray  # (n, 90, 160, 3) uint8
    goal: np.ndarray  # (n, 2) float32: distance (clipped), angle
    wheels: np.ndarray  # (n, 2) float32
    episode: np.ndarray  # (n,) int64

    def __len__(self) -> int:
        return len(self.rgb)

    def take(self, m: np.ndarray) -> Demos:
        return Demos(self.rgb[m], self.goal[m], self.wheels[m], self.episode[m])


def _yaw(q: dict) -> float:
    return 2.0 * math.atan2(q["z"], q["w"])


def demos_from_recording(recording: bytes, episode: int = 0) -> Demos:
    """(image, goal vector, wheels) per control step of one recording with camera frames."""
    goal, pose, image = None, None, None
    rgb, goals, wheels = [], [], []
    for topic, _, m in messages(recording, ["/goal", "/pose", "/camera/image", "/controls"]):
        if topic == "/goal":
            goal = m["pose"]["position"]
        elif topic == "/pose":
            p = m["pose"]
            pose = (p["position"]["x"], p["position"]["y"], _yaw(p["orientation"]))
        elif topic == "/camera/image":
            image = m
        elif goal is not None and pose is not None and image is not None:
            left, right = float(m["left"]), float(m["right"])
            if left == 0.0 and right == 0.0:
                continue
            dx, dy = goal["x"] - pose[0], goal["y"] - pose[1]
            angle = math.remainder(math.atan2(dy, dx) - pose[2], math.tau)
            rgb.append(decode_jpeg(image) if isinstance(image, dict) else image)
            image = rgb[-1]  # decoded once, however many steps share the frame
            goals.append((min(math.hypot(dx, dy), MAX_GOAL_DISTANCE), angle))
            wheels.append((left, right))
    n = len(rgb)
    return Demos(np.stack(rgb) if n else np.zeros((0, HEIGHT, WIDTH, 3), np.uint8),
                 np.asarray(goals, np.float32).reshape(n, 2), np.asarray(wheels, np.float32).reshape(n, 2),
                 np.full(n, episode, np.int64))


def teleop_recordings(episodes: int, seed: int = 0, max_duration_s: float = 60.0) -> list[bytes]:
    """Teleop recordings as the fleet's sim robots make them (robots.sim.drive.SimDrive, camera on),
    in train-split worlds; episodes the worker discards are not kept."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from contracts.policy.worlds import WorldPlan  # lazy: mujoco reads MUJOCO_GL, set just above
    from robots.sim.drive import RigPool, SimDrive  # lazy: mujoco reads MUJOCO_GL, set just above

    pool = RigPool()
    drive = SimDrive("teacher", "r0", 0, seed=seed, plan=WorldPlan(split="train"), camera=True,
                     max_duration_s=max_duration_s, pool=pool)
    out = []
    try:
        for i in range(episodes):
            if drive.begin(f"req{i}", f"claim{i}", "teleop", "drive to the goal", lambda: True):
                drive.abandon()
                continue
            while drive.step():
                pass
            rec = drive.review()
            if rec is not None:
                out.append(rec)
    finally:
        drive.close()
        pool.close()
    return out


def _tensors(d: Demos, idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    x = torch.from_numpy(d.rgb[idx]).permute(0, 3, 1, 2).float().div_(255)
    return x, torch.from_numpy(d.goal[idx]), torch.from_numpy(d.wheels[idx])


@dataclass(frozen=True)
class CILConfig:
    epochs: int = 8
    batch: int = 64
    lr: float = 1e-3
    val_fraction: float = 0.1
    seed: int = 0


@torch.no_grad()
def loss_on(model: CILPilotNet, d: Demos, batch: int = 256) -> float:
    model.eval()
    total = 0.0
    for i in range(0, len(d), batch):
        x, g, y = _tensors(d, np.arange(i, min(i + batch, len(d))))
        total += float(nn.functional.mse_loss(model(x, g), y, reduction="sum")) / 2
    return total / max(len(d), 1)


def train(d: Demos, cfg: CILConfig = CILConfig(), log=print) -> tuple[CILPilotNet, dict]:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    eps = np.unique(d.episode)
    rng.shuffle(eps)
    n_val = max(1, round(len(eps) * cfg.val_fraction))
    is_val = np.isin(d.episode, eps[:n_val])
    tr, va = d.take(~is_val), d.take(is_val)
    model = CILPilotNet()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)

    def batch_losses():
        order = rng.permutation(len(tr))
        for i in range(0, len(order), cfg.batch):
            x, g, y = _tensors(tr, order[i:i + cfg.batch])
            yield nn.functional.mse_loss(model(x, g), y)

    summary = fit(model, opt, cfg.epochs, batch_losses, lambda m: loss_on(m, va), log)
    return model, {**summary, "train_frames": len(tr), "val_frames": len(va)}


class CILDriver:
    """The trained net as a driver for the stack's suite: (env, obs) -> wheels from the camera and goal."""

    def __init__(self, model: CILPilotNet):
        self.model = model.eval()

    @torch.no_grad()
    def __call__(self, env, obs: dict) -> np.ndarray:
        rgb = env.render()
        x = torch.from_numpy(rgb[None]).permute(0, 3, 1, 2).float().div_(255)
        g = torch.from_numpy(np.asarray(obs["goal"], np.float32)[None].copy())
        g[:, 0].clamp_(max=MAX_GOAL_DISTANCE)
        return self.model(x, g).numpy()[0]


def main(argv: list[str] | None = None) -> int:
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m fleet.studies.cil", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=100, help="teleop recordings to drive")
    p.add_argument("--epochs", type=int, default=CILConfig.epochs)
    p.add_argument("--stride", type=int, default=2, help="keep every N-th step (10 Hz frames are near-identical)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=100, help="eval-split worlds")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    recs = teleop_recordings(a.episodes, a.seed)
    demos = [demos_from_recording(r, i) for i, r in enumerate(recs)]
    d = Demos(*(np.concatenate([getattr(x, k) for x in demos]) for k in ("rgb", "goal", "wheels", "episode")))
    d = d.take(np.arange(len(d)) % max(1, a.stride) == 0)
    drive_s = time.perf_counter() - t0
    cfg = CILConfig(epochs=a.epochs, seed=a.seed)
    with open(a.out / "progress.jsonl", "w") as f:
        def emit(line: str) -> None:
            print(line, flush=True)
            f.write(line + "\n")
        model, info = train(d, cfg, emit)
    torch.save(model.state_dict(), a.out / "cil.pt")
    t1 = time.perf_counter()
    figures = stack.evaluate_driver(CILDriver(model), stack.eval_seeds(a.eval_episodes))
    meta = {"command": "python -m fleet.studies.cil " + " ".join(argv), "seed": a.seed, "config": asdict(cfg),
            "recordings": len(recs), "frames": len(d), "drive_s": round(drive_s, 1), **info,
            "eval": {**figures, "wall_s": round(time.perf_counter() - t1, 1)}}
    meta.pop("history")
    (a.out / "meta.json").write_text(json.dumps(meta, indent=2))
    print(json.dumps(meta["eval"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
