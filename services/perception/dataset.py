"""Data sets of camera frames with floor masks: rendered in ProceduralSim, or from the labeler.

A rendered set is deterministic in (world seeds, frames per world, seed): each world is built from
its seed (sim.envspec), and the frames are taken at start poses drawn as the simulator draws them
(free cells of the largest connected region, uniform yaw) by an RNG seeded with (seed, world seed).
Train, validation and test worlds come from sim.envspec's splits, so they never overlap:
training worlds are the first n train-split seeds, validation worlds train-split seeds from
VALIDATION_FIRST, test worlds the eval split.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from contracts.floor import label_frame
from sim.envspec import Split, generate_with_cells, new_start_goal, split_seeds

if TYPE_CHECKING:
    from sim.render import Frames

VALIDATION_FIRST = 900_000  # train-split seeds from here are validation worlds (never trained on)
HEIGHT, WIDTH = 90, 160  # the phone camera (sim.camera.CameraIntrinsics)


@dataclass
class FrameSet:
    rgb: np.ndarray  # (n, 90, 160, 3) uint8
    floor: np.ndarray  # (n, 90, 160) uint8, the training target (ground truth or auto label)
    gt: np.ndarray  # (n, 90, 160) uint8, the simulator's ground truth (labeler sets: the auto label)
    world: np.ndarray  # (n,) int64, the world seed of each frame

    def __len__(self) -> int:
        return len(self.rgb)

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, rgb=self.rgb, floor=self.floor, gt=self.gt, world=self.world)

    @staticmethod
    def load(path: Path) -> FrameSet:
        with np.load(path) as z:
            return FrameSet(z["rgb"], z["floor"], z["gt"], z["world"])

    @staticmethod
    def concat(sets: list[FrameSet]) -> FrameSet:
        return FrameSet(*(np.concatenate([getattr(s, k) for s in sets]) for k in ("rgb", "floor", "gt", "world")))


def world_seeds(split: Split | str, n: int) -> list[int]:
    """Training worlds ("train"), validation worlds ("val", train split from VALIDATION_FIRST) or
    test worlds ("eval")."""
    if split == "val":
        return split_seeds("train", n, first=VALIDATION_FIRST)
    return split_seeds(split, n)  # type: ignore[arg-type]


def frames(seeds: list[int], frames_per_world: int, seed: int = 0) -> Iterator[tuple[int, Frames]]:
    """(world seed, rendered frames) at `frames_per_world` start poses in each world, in order."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim.render import CameraRenderer  # lazy: mujoco reads MUJOCO_GL, set just above
    from sim.world import build  # lazy: mujoco reads MUJOCO_GL, set just above

    renderer = CameraRenderer(WIDTH, HEIGHT)
    try:
        for s in seeds:
            rng = np.random.default_rng([seed, s])
            spec, cells = generate_with_cells(s)
            w = build(spec)
            for _ in range(frames_per_world):
                w.spec = new_start_goal(w.spec, rng, cells)
                w.reset()
                yield s, renderer.frames(w)
    finally:
        renderer.close()


def render(seeds: list[int], frames_per_world: int, seed: int = 0, labels: str = "gt",
           depth_noise: float = 0.0) -> FrameSet:
    """Renders `frames_per_world` frames in each world; `labels` "gt" trains on the simulator's
    segmentation, "auto" on the labeler's pipeline run on the rendered RGB and depth (the fleet's
    case: no ground truth), the depth first multiplied by 1 + N(0, depth_noise) per pixel."""
    if labels not in ("gt", "auto"):
        raise ValueError(f"labels {labels!r}: use 'gt' or 'auto'")
    n = len(seeds) * frames_per_world
    rgb = np.empty((n, HEIGHT, WIDTH, 3), np.uint8)
    floor = np.empty((n, HEIGHT, WIDTH), np.uint8)
    gt = np.empty((n, HEIGHT, WIDTH), np.uint8)
    world = np.repeat(np.asarray(seeds, np.int64), frames_per_world)
    for k, (s, f) in enumerate(frames(seeds, frames_per_world, seed)):
        if k % frames_per_world == 0:
            noise = np.random.default_rng([seed, s, 1])  # each world's own, as its poses
        rgb[k], gt[k] = f.rgb, f.floor
        if labels == "auto":
            d = f.depth
            if depth_noise > 0:
                d = d * (1 + depth_noise * noise.standard_normal(d.shape)).astype(np.float32)
            floor[k] = label_frame(f.rgb, d).mask
        else:
            floor[k] = f.floor
    return FrameSet(rgb, floor, gt, world)


def cached(path: Path | None, split: str, worlds: int, frames_per_world: int, seed: int = 0,
           labels: str = "gt", depth_noise: float = 0.0) -> FrameSet:
    """`render`, kept as an .npz under `path` (a folder) so that repeated runs render once."""
    depth_noise = depth_noise if labels == "auto" else 0.0
    if path is None:
        return render(world_seeds(split, worlds), frames_per_world, seed, labels, depth_noise)
    tag = f"-n{depth_noise:g}" if depth_noise > 0 else ""
    f = path / f"{split}-w{worlds}-f{frames_per_world}-s{seed}-{labels}{tag}.npz"
    if f.exists():
        return FrameSet.load(f)
    fs = render(world_seeds(split, worlds), frames_per_world, seed, labels, depth_noise)
    fs.save(f)
    return fs
