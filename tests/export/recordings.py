"""Recordings with real camera frames for the export tests.

Camera frame k is one flat grey of level `shade(k)`, so the frame a video shows can be told apart
after lossy coding; the camera runs 30 ms behind the controls, so control step k sees camera frame
k - 1 (and step 0 the first frame).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from bus.recording import EpisodeMeta, RecordingWriter, jpeg_msg, pose_msg, stamp

T0 = 1_800_000_000_000_000_000
DT = 100_000_000  # 10 Hz
CAMERA_LAG = 30_000_000


def shade(k: int) -> int:
    return 16 + (8 * k) % 224


def jpeg(level: int, h: int = 90, w: int = 160) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((h, w, 3), level, np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


def rich_recording(user: str, claim_id: str, request_id: str, *, robot: str = "r1", steps: int = 20, seed: int = 0,
                   task: str = "drive to the kitchen", goal: tuple[float, float] = (3.0, 1.0),
                   stop_reason: str = "goal_reached", lost_at: int | None = None, bump_at: int | None = None,
                   bad_frames: tuple[int, ...] = (), size: tuple[int, int] = (90, 160)) -> bytes:
    w = RecordingWriter()
    t0 = T0 + seed * 10**12
    w.add("/goal", t0, pose_msg(t0, goal[0], goal[1], 0.0))
    for k in range(steps):
        t = t0 + k * DT
        tc = t + CAMERA_LAG
        frame = b"not a jpeg" if k in bad_frames else jpeg(shade(k), *size)
        w.add("/camera/image", tc, jpeg_msg(tc, frame))
        x, y, yaw = 0.1 * k, 0.02 * k * k / steps, 0.05 * k
        w.add("/pose", t, pose_msg(t, x, y, yaw))
        ok = lost_at is None or k < lost_at
        w.add("/tracking", t, {"timestamp": stamp(t), "source": "visual" if ok else "ekf", "ok": ok,
                               "covariance": [0.01] * 9})
        if bump_at == k:
            w.add("/bumper", t, {"timestamp": stamp(t), "code": "cf"})
        w.add("/controls", t, {"timestamp": stamp(t), "left": round(0.5 + 0.01 * k, 3),
                               "right": round(0.5 - 0.01 * k, 3)})
    meta = EpisodeMeta(request_id=request_id, claim_id=claim_id, user=user, robot=robot, mode="teleop",
                       policy_version="", task=task, stop_reason=stop_reason,
                       start_goal_m=math.hypot(*goal), picked_up=False, steps=steps, started_ns=t0,
                       ended_ns=t0 + steps * DT)
    return w.finish(meta)
