"""`fleet sim ...`: look at ProceduralSim worlds.

fleet sim render --seed N [--out DIR]   top view (start, goal, path) and the robot's RGB,
                                        depth and floor segmentation at the start, as PNGs
fleet sim spec --seed N                 the world's EnvSpec as JSON
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _render(args: argparse.Namespace) -> int:
    import cv2  # lazy: cv2 only where images are written
    import numpy as np  # lazy: with cv2, for the images

    from sim.envspec import generate, plan_path  # lazy: mujoco and cv2; `fleet` starts without them
    from sim.render import CameraRenderer, top_view  # lazy: mujoco and cv2; `fleet` starts without them
    from sim.world import build  # lazy: mujoco and cv2; `fleet` starts without them

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec = generate(args.seed)
    top = out / f"seed{args.seed}_top.png"
    top_view(spec, path=plan_path(spec), out=top)
    world = build(spec)
    renderer = CameraRenderer(world.intrinsics.width, world.intrinsics.height)
    try:
        frames = renderer.frames(world)
    finally:
        renderer.close()
    scale = args.scale
    big = (world.intrinsics.width * scale, world.intrinsics.height * scale)
    written = [top]
    rgb = cv2.resize(cv2.cvtColor(frames.rgb, cv2.COLOR_RGB2BGR), big, interpolation=cv2.INTER_NEAREST)
    depth = np.clip(frames.depth / 5.0, 0, 1)
    depth_img = cv2.applyColorMap((255 * (1 - depth)).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    seg = (frames.floor * 255).astype(np.uint8)
    for name, img in (("rgb", rgb), ("depth", depth_img), ("segmentation", seg)):
        path = out / f"seed{args.seed}_{name}.png"
        cv2.imwrite(str(path), cv2.resize(img, big, interpolation=cv2.INTER_NEAREST))
        written.append(path)
    for p in written:
        print(p)
    return 0


def _spec(args: argparse.Namespace) -> int:
    from sim.envspec import generate  # lazy: mujoco and cv2; `fleet` starts without them

    print(json.dumps(generate(args.seed).to_dict(), indent=1))
    return 0


def _scale(text: str) -> int:
    """A whole upscale factor, at least 1 (0 made an empty image that cv2 refused with a traceback)."""
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number, at least 1")
    return n


def register(subparsers: argparse._SubParsersAction) -> None:
    sim = subparsers.add_parser("sim", help="ProceduralSim: render and inspect procedural worlds")
    sub = sim.add_subparsers(dest="sim_command", required=True, metavar="SIM_COMMAND")
    p = sub.add_parser(
        "render", help="write PNGs: top view with start, goal and path; RGB, depth, segmentation"
    )
    p.add_argument("--seed", type=int, required=True, help="world seed (>= 1e9: an evaluation seed)")
    p.add_argument("--out", default="sim_render", help="output folder (default: ./sim_render)")
    p.add_argument("--scale", type=_scale, default=4, help="upscale the 160x90 camera images (default 4)")
    p.set_defaults(func=_render)
    p = sub.add_parser("spec", help="print a world's EnvSpec as JSON")
    p.add_argument("--seed", type=int, required=True, help="world seed (>= 1e9: an evaluation seed)")
    p.set_defaults(func=_spec)
