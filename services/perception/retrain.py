"""Continuous retraining of the backbone as the fleet's labelled data grows (the paper's future work).

    python -m services.perception.retrain --data SITE [--every 300] [--min-new-frames 200] [--once]

Each round: when the labeler's live data set (`all`) holds at least `--min-new-frames` more frames
than the last round trained on, the U-Net is trained on it from scratch (dice, Adam, the best
epoch by the validation loss on whole held-back episodes, unet.train), exported to ONNX, and
measured on the held-out set beside the live perception version (fetched through the public policy
keys, as robots fetch it). The candidate is published and promoted, with the live one as its
parent, only when it beats the live one's mIoU there (or none is live); robots then switch to it as
they do for control policies. Either way the round's figures are logged to `--out`/rounds.jsonl.

The held-out set is `--holdout-worlds` eval-split ProceduralSim worlds with the simulator's own
floor (no fleet frame is ever in it); a site of real robots would hold out labelled episodes of
workers that never train instead.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import zenoh

from bus.errors import FleetError
from bus.runner import setup_logging
from bus.session import close_session, open_session
from bus.site import Site, default_data_dir
from services.perception.dataset import FrameSet, cached
from services.perception.export import export_onnx
from services.perception.fleet_data import labeler, labelled_frames, live_backbone, publish, split_by_episode
from services.perception.train import onnx_figures
from services.perception.unet import UNetConfig, train

log = logging.getLogger("perception.retrain")


@dataclass
class RetrainConfig:
    min_new_frames: int = 200
    epochs: int = 50
    batch: int = 32
    lr: float = 1e-3
    seed: int = 0
    val_fraction: float = 0.1


@dataclass
class RetrainState:
    trained_frames: int = 0  # the data set's size at the last round that trained
    rounds: list[dict[str, Any]] = field(default_factory=list)


def beats(candidate: dict[str, float], live: dict[str, float] | None) -> bool:
    """Publish when there is no live version, or the candidate's held-out mIoU is higher."""
    return live is None or candidate["miou"] > live["miou"]


def retrain_once(session: zenoh.Session, holdout: FrameSet, state: RetrainState, cfg: RetrainConfig,
                 work: Path, echo=lambda line: None) -> dict[str, Any] | None:
    """One round; None when the data set has not grown enough to train."""
    all_ = next(d for d in labeler(session, "datasets") if d["name"] == "all")
    if all_["frames"] == 0 or all_["frames"] < state.trained_frames + cfg.min_new_frames:
        return None
    fs, desc = labelled_frames(session, "all")
    train_set, val_set = split_by_episode(fs, cfg.val_fraction, cfg.seed)
    started = time.perf_counter()
    model, info = train(train_set, val_set, UNetConfig(epochs=cfg.epochs, batch=cfg.batch, lr=cfg.lr, seed=cfg.seed),
                        echo)
    work.mkdir(parents=True, exist_ok=True)
    path = export_onnx(model, work / "candidate.onnx", name="unet-fleet")
    candidate = onnx_figures(path, holdout.rgb, holdout.gt)
    live = live_backbone(session)
    live_figs = onnx_figures(live[1], holdout.rgb, holdout.gt) if live else None
    rnd: dict[str, Any] = {
        "time_ns": time.time_ns(), "dataset_frames": desc["frames"], "episodes": desc["episodes"],
        "train_frames": len(train_set), "val_frames": len(val_set), "best_epoch": info["best_epoch"],
        "train_s": round(time.perf_counter() - started, 1), "candidate": candidate,
        "live": {"version": live[0]["version"], **live_figs} if live and live_figs else None, "published": None}
    if beats(candidate, live_figs):
        figures = {"miou": candidate["miou"], "boundary_mae_px": candidate["boundary_mae_px"],
                   "holdout_frames": candidate["frames"], "train_frames": len(train_set)}
        v = publish(session, path.read_bytes(), figures, parent=live[0]["version"] if live else "",
                    episodes=desc["episodes"], promote=True,
                    note=f"retrained on {desc['frames']} labelled frames of {desc['episodes']} fleet episodes")
        rnd["published"] = v["version"]
    state.trained_frames = desc["frames"]
    state.rounds.append(rnd)
    return rnd


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.perception.retrain", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=default_data_dir(), help="the site's data folder")
    p.add_argument("--every", type=float, default=300.0, help="seconds between rounds")
    p.add_argument("--once", action="store_true", help="one round, then exit")
    p.add_argument("--min-new-frames", type=int, default=RetrainConfig.min_new_frames)
    p.add_argument("--epochs", type=int, default=RetrainConfig.epochs)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--holdout-worlds", type=int, default=20)
    p.add_argument("--frames-per-world", type=int, default=20)
    p.add_argument("--cache", type=Path, default=Path("data/perception"), help="the rendered held-out set's cache")
    p.add_argument("--out", type=Path, default=None, help="default: <data>/perception")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    setup_logging("perception")
    torch.set_num_threads(a.threads)
    site = Site(a.data.resolve())
    out = a.out or site.service_dir("perception")
    cfg = RetrainConfig(min_new_frames=a.min_new_frames, epochs=a.epochs, seed=a.seed)
    holdout = cached(a.cache, "eval", a.holdout_worlds, a.frames_per_world, a.seed, "gt")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(site.bus("learner"), persistent=True, stop=stop)
    state = RetrainState()
    try:
        while True:
            try:
                rnd = retrain_once(session, holdout, state, cfg, out)
            except FleetError as e:
                log.info("no round: %s", e)
                rnd = None
            if rnd is None:
                log.info("no round: the labelled set has not grown by %d frames since %d", cfg.min_new_frames,
                         state.trained_frames)
            else:
                log.info("round: %s", json.dumps({k: v for k, v in rnd.items() if k != "time_ns"}))
                with open(out / "rounds.jsonl", "a") as f:
                    f.write(json.dumps(rnd) + "\n")
            if a.once or stop.wait(a.every):
                return 0
    finally:
        close_session(session)


if __name__ == "__main__":
    raise SystemExit(main())
