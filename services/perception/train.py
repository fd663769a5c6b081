"""Trains the floor-segmentation backbone on rendered worlds and measures it on held-out ones.

    python -m services.perception.train --envs 72 --seed 0 --out data/runs/unet72

Data: `--frames-per-world` frames at random start poses in each of `--envs` training-split worlds,
labelled by the labeler's pipeline on the rendered RGB and depth (`--labels auto`, the fleet's
case: no ground truth; `--depth-noise` multiplies the depth by 1 + N(0, s) per pixel, as a
phone's depth is noisy) or by the simulator's segmentation (`--labels gt`); validation worlds
(train split from dataset.VALIDATION_FIRST) labelled the same way choose the checkpoint; the test
set is eval-split worlds with the simulator's ground truth. The U-Net trains with the dice loss,
Adam, 50 epochs, the checkpoint with the best validation loss kept (unet.train).

Written to `--out`: best.pt, progress.jsonl, meta.json (command, seed, data, figures: the test
mIoU and boundary MAE of the torch model and of the exported ONNX file, the auto labels' mIoU and
MAE against the simulator's floor on the training frames), and backbone.onnx (export.py).
`--pretrained DIR` also copies backbone.onnx and meta.json there.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from services.perception import metrics
from services.perception.dataset import cached
from services.perception.export import OnnxBackbone, export_onnx
from services.perception.unet import UNetConfig, evaluate, train


def onnx_figures(path: Path | bytes, rgb: np.ndarray, gt: np.ndarray, batch: int = 256) -> dict[str, float]:
    """The exported file's figures on a test set (its floor output > 0.5), as a robot runs it."""
    b = OnnxBackbone(path)
    masks = np.concatenate([(b(rgb[i:i + batch])[1] > 0.5).astype(np.uint8) for i in range(0, len(rgb), batch)])
    return metrics.figures(masks, gt)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.perception.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", type=int, default=72, help="training worlds (train split, from seed 0)")
    p.add_argument("--frames-per-world", type=int, default=20)
    p.add_argument("--val-worlds", type=int, default=12)
    p.add_argument("--test-worlds", type=int, default=50, help="held-out eval-split worlds")
    p.add_argument("--labels", choices=("auto", "gt"), default="auto")
    p.add_argument("--depth-noise", type=float, default=0.0, help="relative depth noise before auto labelling")
    p.add_argument("--epochs", type=int, default=UNetConfig.epochs)
    p.add_argument("--batch", type=int, default=UNetConfig.batch)
    p.add_argument("--lr", type=float, default=UNetConfig.lr)
    p.add_argument("--base", type=int, default=UNetConfig.base, help="channels of the U-Net's first level")
    p.add_argument("--seed", type=int, default=0, help="poses, depth noise, initialisation and batches")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--data", type=Path, default=Path("data/perception"), help="rendered sets are cached here")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--pretrained", type=Path, default=None, help="also copy backbone.onnx + meta.json here")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = parser().parse_args(argv)
    torch.set_num_threads(a.threads)
    cfg = UNetConfig(epochs=a.epochs, seed=a.seed, batch=a.batch, lr=a.lr, base=a.base)
    fpw, noise = a.frames_per_world, a.depth_noise
    t0 = time.perf_counter()
    train_set = cached(a.data, "train", a.envs, fpw, a.seed, a.labels, noise)
    val_set = cached(a.data, "val", a.val_worlds, fpw, a.seed, a.labels, noise)
    test_set = cached(a.data, "eval", a.test_worlds, fpw, a.seed, "gt")
    data_s = time.perf_counter() - t0
    a.out.mkdir(parents=True, exist_ok=True)
    with open(a.out / "progress.jsonl", "w") as log:
        def emit(line: str) -> None:
            print(line, flush=True)
            log.write(line + "\n")
        t1 = time.perf_counter()
        model, info = train(train_set, val_set, cfg, emit)
        train_s = time.perf_counter() - t1
    torch.save(model.state_dict(), a.out / "best.pt")
    # the version says what made it, as the learner's shipped policies' do (ours-pretrain-seed1-step100000)
    version = f"unet-b{a.base}-train-envs{a.envs}-seed{a.seed}-epoch{info['best_epoch']}"
    onnx_path = export_onnx(model, a.out / "backbone.onnx", version=version, name=f"unet-b{a.base}")
    test = evaluate(model, test_set)
    meta = {
        "command": "python -m services.perception.train " + " ".join(argv), "version": version,
        "seed": a.seed, "config": asdict(cfg),
        "data": {"envs": a.envs, "frames_per_world": fpw, "labels": a.labels, "depth_noise": noise,
                 "train_frames": len(train_set), "val_worlds": a.val_worlds, "val_frames": len(val_set),
                 "test_worlds": a.test_worlds, "test_frames": len(test_set), "render_s": round(data_s, 1)},
        "best_epoch": info["best_epoch"], "best_val_loss": info["best_val_loss"], "train_s": round(train_s, 1),
        "figures": {
            "test_miou": test["miou"], "test_boundary_mae_px": test["boundary_mae_px"],
            "onnx": onnx_figures(onnx_path, test_set.rgb, test_set.gt),
            # The training labels against the simulator's floor (auto labels: the labeler's accuracy).
            "labels_vs_gt": metrics.figures(train_set.floor, train_set.gt),
        },
        "onnx_bytes": onnx_path.stat().st_size,
    }
    (a.out / "meta.json").write_text(json.dumps(meta, indent=2))
    if a.pretrained:
        a.pretrained.mkdir(parents=True, exist_ok=True)
        shutil.copy(onnx_path, a.pretrained / "backbone.onnx")
        (a.pretrained / "meta.json").write_text(json.dumps(meta, indent=2))
    print(json.dumps(meta["figures"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
