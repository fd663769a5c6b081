"""The labeler's throughput and the backbone's inference time, on one core.

    python bench/labeler.py [--quick] [--out bench/results/labeler.json]

frames_labelled_per_s: `contracts.labels.label_recording` on a recording of frames rendered
in eval-split worlds (JPEG camera frames and 16-bit depth, as a phone records them): decoding,
the inverse depth's y-gradient mask, GrabCut and the boundary, everything the labeler process does
per frame but the bus. Beside it, the same frames through the steps alone (decode, gradient mask,
GrabCut) so that the cost is located.

backbone_ms_per_frame: the shipped backbone (services/perception/pretrained/backbone.onnx; an
untrained U-Net of the same size when none is shipped: the same graph, the same time) on one
onnxruntime thread, one 90 x 160 frame per call, as a robot runs it. Beside it the PyTorch model
on one thread.

OpenCV and torch are held to one thread. Figures are medians over rounds, with min and max: the
machine is shared.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from contracts.floor import grabcut_refine, gradient_mask, inverse_depth  # noqa: E402
from contracts.labels import frames_of, label_recording  # noqa: E402
from fleet.benchmark import emit  # noqa: E402
from fleet.camera_data import camera_recording, rendered_frames  # noqa: E402
from services.perception.dataset import world_seeds  # noqa: E402
from services.perception.export import OnnxBackbone, export_onnx  # noqa: E402
from services.perception.unet import UNet, UNetConfig  # noqa: E402

PRETRAINED = ROOT / "services" / "perception" / "pretrained" / "backbone.onnx"


def rounds(fn: Callable[[], float], n: int) -> dict[str, float]:
    xs = [fn() for _ in range(n)]
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "rounds": n}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer frames and rounds (under a minute)")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "labeler.json")
    a = p.parse_args(argv)
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    worlds, per_world, n_rounds, calls = (3, 4, 3, 300) if a.quick else (10, 6, 5, 1000)

    fs, depth = rendered_frames(world_seeds("eval", worlds), per_world, seed=0)
    rec = camera_recording("bench", "c", "r", fs.rgb, depth)
    n = len(fs)

    def labelling() -> float:
        t = time.perf_counter()
        labels = label_recording(rec)
        assert len(labels) == n
        return n / (time.perf_counter() - t)

    f = frames_of(rec)
    inits = [gradient_mask(inverse_depth(d)) for d in f.depth]

    def step(fn: Callable[[int], object]) -> Callable[[], float]:
        def run() -> float:
            t = time.perf_counter()
            for i in range(n):
                fn(i)
            return (time.perf_counter() - t) / n * 1e3
        return run

    label = rounds(labelling, n_rounds)
    t = time.perf_counter()
    frames_of(rec)
    steps = {"decode_ms_per_frame": (time.perf_counter() - t) / n * 1e3,
             "gradient_mask_ms_per_frame": rounds(step(lambda i: gradient_mask(inverse_depth(f.depth[i]))),
                                                  n_rounds)["median"],
             "grabcut_ms_per_frame": rounds(step(lambda i: grabcut_refine(f.rgb[i], inits[i])), n_rounds)["median"]}

    shipped = PRETRAINED.exists()
    with tempfile.TemporaryDirectory() as tmp:
        path = PRETRAINED
        if not shipped:
            torch.manual_seed(0)
            path = export_onnx(UNet(UNetConfig()).eval(), Path(tmp) / "b.onnx")
        backbone = OnnxBackbone(path, threads=1)
        frame = fs.rgb[:1]
        for _ in range(20):
            backbone(frame)

        def onnx_ms() -> float:
            t = time.perf_counter()
            for _ in range(calls):
                backbone(frame)
            return (time.perf_counter() - t) / calls * 1e3

        onnx = rounds(onnx_ms, n_rounds)
        size = path.stat().st_size
    unet = UNet(UNetConfig()).eval()
    x = torch.from_numpy(fs.rgb[:1]).permute(0, 3, 1, 2).float() / 255

    @torch.no_grad()
    def torch_ms() -> float:
        t = time.perf_counter()
        for _ in range(calls // 3):
            unet(x)
        return (time.perf_counter() - t) / (calls // 3) * 1e3

    tm = rounds(torch_ms, n_rounds)
    result = {
        "frames_labelled_per_s": label["median"],
        "backbone_ms_per_frame": onnx["median"],
        "labelling": {**label, "frames": n, "worlds": worlds, **steps},
        "backbone": {"onnx_ms": onnx, "torch_ms": tm, "shipped": shipped, "onnx_bytes": size,
                     "params": sum(p.numel() for p in unet.parameters())},
        "quick": a.quick, "threads": 1,
    }
    print(f"{'':34}{'median':>10}{'min':>10}{'max':>10}")
    print(f"{'frames labelled / s':34}{label['median']:10.1f}{label['min']:10.1f}{label['max']:10.1f}")
    for k, v in steps.items():
        print(f"  {k:32}{v:10.2f}")
    print(f"{'backbone ONNX ms / frame':34}{onnx['median']:10.3f}{onnx['min']:10.3f}{onnx['max']:10.3f}")
    print(f"{'backbone torch ms / frame':34}{tm['median']:10.3f}{tm['min']:10.3f}{tm['max']:10.3f}")
    print(f"backbone: {'shipped' if shipped else 'untrained, same graph'}, {size} bytes, "
          f"{result['backbone']['params']} parameters; {n} frames from {worlds} worlds, {n_rounds} rounds")
    return emit(result, a.out)


if __name__ == "__main__":
    raise SystemExit(main())
