"""Sim robots with a camera record the depth rendered with each frame (`/camera/depth`, 16UC1 mm), which the
labeler labels from; without the camera they record neither. Off the bus (robots.sim.drive.SimDrive).

Run as a script it measures what the depth costs per frame (docs/robots.md):

    python tests/robots/test_sim_depth.py [--episodes 6] [--repeats 3]
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import time

import numpy as np

from bus import recording
from contracts.labels import frames_of, label_recording
from robots.sim.drive import SimDrive
from services.perception.metrics import confusion, miou


def drive_one(d: SimDrive) -> tuple[bytes | None, dict[int, np.ndarray], dict[int, np.ndarray]]:
    """One teleop episode; the recording, and per recorded frame time what the simulator rendered with it:
    the ground-truth floor and the depth (m)."""
    assert d.begin("req", f"alice/c{d.episodes}", "teleop", "drive to the goal", lambda: True) == []
    floor, depth = {}, {}
    while True:
        more = d.step()
        cam = d.rig.camera if d.rig is not None else None
        if cam is not None and cam.last_ns == d.now_ns and cam.last is not None and cam.last.depth is not None:
            floor[d.now_ns], depth[d.now_ns] = cam.last.floor, cam.last.depth
        if not more:
            break
    return d.review(), floor, depth


def test_the_camera_records_the_depth_rendered_with_each_frame():
    d = SimDrive("alice", "alice-r0", 0, seed=4, camera=True, max_duration_s=6)
    data, floor, depth = drive_one(d)
    assert data is not None
    insp = recording.inspect(data)  # the gateway's own check takes it
    assert insp.rejection is None, insp.rejection
    n = insp.message_counts["/camera/image"]
    assert n >= 20 and insp.message_counts["/camera/depth"] == n
    images = [t for _, t, _ in recording.messages(data, ["/camera/image"])]
    depths = [(t, m) for _, t, m in recording.messages(data, ["/camera/depth"])]
    assert [t for t, _ in depths] == images  # each depth image at its frame's time
    assert set(images) == set(depth)
    t, m = depths[len(depths) // 2]
    assert (m["encoding"], m["width"], m["height"], m["step"]) == ("16UC1", 160, 90, 320)
    back = recording.decode_depth(m)
    rendered = depth[t]
    assert np.abs(back - np.clip(rendered, 0, 65.535)).max() <= 0.0005 + 1e-6  # mm, rounded
    assert 0.05 < float(np.median(back)) < 30

    # The labeler finds the depth of every frame and labels the floor the simulator rendered.
    f = frames_of(data)
    assert len(f.rgb) == n and all(x is not None for x in f.depth)
    labels = label_recording(data, sha="ab" * 32)
    assert labels.meta["depth"] == "recorded" and len(labels) == n
    gt = np.stack([floor[int(t)] for t in labels.t_ns])
    assert miou(confusion(labels.mask, gt)) > 0.95


def test_no_depth_without_the_camera_or_when_turned_off():
    plain = SimDrive("alice", "alice-r0", 0, seed=4, max_duration_s=3)
    data, _, _ = drive_one(plain)
    counts = recording.inspect(data).message_counts
    assert "/camera/image" not in counts and "/camera/depth" not in counts
    jpeg_only = SimDrive("alice", "alice-r0", 0, seed=4, camera=True, depth=False, max_duration_s=3)
    data, _, _ = drive_one(jpeg_only)
    insp = recording.inspect(data)
    assert insp.rejection is None and insp.message_counts["/camera/image"] >= 20
    assert "/camera/depth" not in insp.message_counts


def test_depth_and_jpeg_only_rigs_are_not_mixed_in_the_pool():
    a = SimDrive("alice", "alice-r0", 0, seed=4, camera=True, max_duration_s=2)
    b = SimDrive("alice", "alice-r1", 1, seed=4, camera=True, depth=False, max_duration_s=2, pool=a.pool)
    drive_one(a)
    data, _, _ = drive_one(b)  # a's rig is free, but it renders depth: b gets its own
    assert "/camera/depth" not in recording.inspect(data).message_counts
    assert a.pool.made == 2
    data, _, _ = drive_one(a)
    assert "/camera/depth" in recording.inspect(data).message_counts and a.pool.made == 2


def test_the_depth_message_is_the_recordings_contract():
    from contracts import labels

    assert labels.depth_msg is recording.depth_msg and labels.decode_depth is recording.decode_depth
    d = np.array([[0.0, -1.0, np.nan], [np.inf, 70.0, 1.23449]], np.float32)
    back = recording.decode_depth(recording.depth_msg(0, d))
    np.testing.assert_allclose(back, [[0, 0, 0], [0, 65.535, 1.234]], atol=1e-6)  # 0: no return


# ---- the measurement (not a test) ----

def measure(episodes: int, repeats: int, max_duration_s: float) -> dict:
    """Per recorded frame: the process's CPU (all threads: Mesa's llvmpipe renders on its own) and the wall time
    of stepping with the camera (JPEG only) and with the camera and depth, the same episodes (seeds), the two
    alternating, median over repeats; the recording's bytes per frame; the parts alone."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    rounds: dict[str, list[dict]] = {"jpeg": [], "depth": []}
    for _, mode in itertools.product(range(repeats), ("jpeg", "depth")):
        d = SimDrive("bench", "bench-r0", 0, seed=7, camera=True, depth=mode == "depth", max_duration_s=max_duration_s)
        cpu = wall = review = 0.0
        frames = size = 0
        for _ in range(episodes):
            assert d.begin("req", f"bench/c{d.episodes}", "teleop", "t", lambda: True) == []
            c, w = time.process_time(), time.perf_counter()
            while d.step():
                pass
            cpu, wall = cpu + time.process_time() - c, wall + time.perf_counter() - w
            c = time.process_time()
            data = d.review()
            review += time.process_time() - c
            assert data is not None
            frames += recording.inspect(data).message_counts["/camera/image"]
            size += len(data)
        rounds[mode].append({"step_cpu_ms": 1e3 * cpu / frames, "step_wall_ms": 1e3 * wall / frames,
                             "review_cpu_ms": 1e3 * review / frames, "bytes": size / frames, "frames": frames})
        d.close()
    med = {m: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for m, rs in rounds.items()}

    # The parts alone, in one world: CPU of the process per call, median of 5 batches of 40.
    d = SimDrive("bench", "bench-r0", 0, seed=7, camera=True, max_duration_s=max_duration_s)
    d.begin("req", "bench/c0", "teleop", "t", lambda: True)
    env = d.rig.env

    def cpu_ms(f, n=40, batches=5) -> float:
        out = []
        for _ in range(batches):
            t = time.process_time()
            for _ in range(n):
                f()
            out.append((time.process_time() - t) / n)
        return 1e3 * statistics.median(out)

    depth = env.frames().depth
    parts = {"render_rgb_cpu_ms": cpu_ms(env.render), "render_rgb_and_depth_cpu_ms": cpu_ms(env.frames),
             "depth_msg_json_cpu_ms": cpu_ms(lambda: json.dumps(recording.depth_msg(0, depth)).encode())}
    d.abandon()
    d.close()
    j, dp = med["jpeg"], med["depth"]
    return {"episodes": episodes, "repeats": repeats, "jpeg": j, "depth": dp,
            "extra_cpu_ms_per_frame": dp["step_cpu_ms"] + dp["review_cpu_ms"] - j["step_cpu_ms"] - j["review_cpu_ms"],
            "extra_wall_ms_per_frame": dp["step_wall_ms"] - j["step_wall_ms"],
            "extra_bytes_per_frame": dp["bytes"] - j["bytes"], **parts,
            "spread_step_cpu_ms": {m: [round(r["step_cpu_ms"], 3) for r in rs] for m, rs in rounds.items()}}


if __name__ == "__main__":
    p = argparse.ArgumentParser(description="what recording depth with each sim camera frame costs")
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--max-duration", type=float, default=20.0)
    a = p.parse_args()
    r = measure(a.episodes, a.repeats, a.max_duration)
    for mode in ("jpeg", "depth"):
        m = r[mode]
        print(f"{mode:6s} step CPU {m['step_cpu_ms']:.3f} ms/frame (wall {m['step_wall_ms']:.3f}), review CPU "
              f"{m['review_cpu_ms']:.3f} ms/frame, {m['bytes'] / 1e3:.1f} kB/frame ({m['frames']} frames a round)")
    print(f"extra per frame: CPU {r['extra_cpu_ms_per_frame']:.3f} ms (wall {r['extra_wall_ms_per_frame']:.3f} ms), "
          f"{r['extra_bytes_per_frame'] / 1e3:.1f} kB; alone: render rgb {r['render_rgb_cpu_ms']:.3f} ms, "
          f"rgb + depth {r['render_rgb_and_depth_cpu_ms']:.3f} ms, depth message {r['depth_msg_json_cpu_ms']:.3f} ms")
    print(json.dumps(r))
