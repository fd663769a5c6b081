"""Recordings with camera frames and depth rendered in ProceduralSim, for tests and benchmarks."""

from __future__ import annotations

import cv2
import numpy as np

from bus.recording import EpisodeMeta, RecordingWriter, jpeg_msg, pose_msg, stamp
from contracts.labels import depth_msg
from services.perception.dataset import FrameSet, frames


def rendered_frames(seeds: list[int], frames_per_world: int, seed: int = 0) -> tuple[FrameSet, np.ndarray]:
    """Frames of `frames_per_world` start poses in each world: the FrameSet (rgb, gt floor) and the
    metric depth (n, 90, 160) float32."""
    rgb, floor, depth, world = [], [], [], []
    for s, f in frames(seeds, frames_per_world, seed):
        rgb.append(f.rgb)
        floor.append(f.floor)
        depth.append(f.depth.astype(np.float32))
        world.append(s)
    fl = np.stack(floor).astype(np.uint8)
    return FrameSet(np.stack(rgb), fl, fl, np.array(world, np.int64)), np.stack(depth)


def camera_recording(user: str, claim_id: str, request_id: str, rgb: np.ndarray, depth: np.ndarray | None,
                     robot: str = "r1", seed: int = 0, quality: int = 90, depth_encoding: str = "16UC1") -> bytes:
    """A valid teleop recording (goal 3 m ahead, one control per frame) whose camera frames are
    `rgb` (n, h, w, 3) as JPEG and, unless None, whose depth images are `depth` (n, h, w) metres."""
    w = RecordingWriter()
    t0 = 1_700_000_000_000_000_000 + seed * 1_000_000_000
    dt = 100_000_000
    n = len(rgb)
    w.add("/goal", t0, pose_msg(t0, 3.0, 0.0, 0.0))
    for i in range(n):
        t = t0 + i * dt
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb[i], cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok
        w.add("/camera/image", t, jpeg_msg(t, jpeg.tobytes()))
        if depth is not None:
            w.add("/camera/depth", t, depth_msg(t, depth[i], depth_encoding))
        w.add("/pose", t, pose_msg(t, 3.0 * i / max(1, n), 0.0, 0.0))
        w.add("/controls", t, {"timestamp": stamp(t), "left": 0.5, "right": 0.5})
    meta = EpisodeMeta(request_id=request_id, claim_id=claim_id, user=user, robot=robot, mode="teleop",
                       policy_version="", task="drive to the goal", stop_reason="goal_reached", start_goal_m=3.0,
                       picked_up=False, steps=n, started_ns=t0, ended_ns=t0 + n * dt)
    return w.finish(meta)
