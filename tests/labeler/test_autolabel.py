"""Each labelling step on rendered ProceduralSim frames, whose floor is known (the simulator's
segmentation); eval-split worlds, poses drawn by a seeded RNG."""

import numpy as np
import pytest

from contracts.floor import (
    LabelConfig,
    boundary,
    grabcut_refine,
    gradient_mask,
    inverse_depth,
    label_frame,
)
from services.perception.dataset import render, world_seeds
from services.perception.metrics import confusion, miou
from sim.render import mask_boundary


@pytest.fixture(scope="module")
def frames():
    # 8 held-out worlds, 2 poses each: rgb, depth and ground-truth floor.
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim.envspec import generate_with_cells, new_start_goal
    from sim.render import CameraRenderer
    from sim.world import build

    r = CameraRenderer(160, 90)
    out = []
    for s in world_seeds("eval", 8):
        rng = np.random.default_rng([0, s])
        spec, cells = generate_with_cells(s)
        w = build(spec)
        for _ in range(2):
            w.spec = new_start_goal(w.spec, rng, cells)
            w.reset()
            out.append(r.frames(w))
    r.close()
    return out


def test_inverse_depth_zero_where_invalid():
    d = np.array([[2.0, 0.0, np.inf, 1000.0, np.nan]], np.float32)
    np.testing.assert_allclose(inverse_depth(d, max_depth=50.0), [[0.5, 0, 0, 0, 0]])


def test_floor_gradient_of_inverse_depth_is_constant(frames):
    # The reason the threshold works: on the floor, d(1/z)/dv = 1 / (camera height * fy).
    f = max(frames, key=lambda f: f.floor.sum())
    inv = inverse_depth(f.depth)
    g = inv[2:] - inv[:-2]
    on_floor = (f.floor[2:] & f.floor[1:-1] & f.floor[:-2]).astype(bool)
    vals = 0.5 * g[on_floor]
    assert np.std(vals) / np.mean(vals) < 0.05


def test_gradient_mask_alone_finds_the_floor(frames):
    c = sum(confusion(gradient_mask(inverse_depth(f.depth)), f.floor) for f in frames)
    assert miou(c) > 0.98


def test_grabcut_repairs_a_noisy_initial_mask(frames):
    # Noisy depth (10 % per pixel, like a phone's) makes the gradient mask ragged; GrabCut on the
    # RGB image recovers the floor.
    rng = np.random.default_rng(0)
    cfg = LabelConfig()
    before, after = np.zeros(4, np.int64), np.zeros(4, np.int64)
    for f in frames:
        noisy = f.depth * (1 + 0.1 * rng.standard_normal(f.depth.shape)).astype(np.float32)
        initial = gradient_mask(inverse_depth(noisy), cfg)
        before += confusion(initial, f.floor)
        after += confusion(grabcut_refine(f.rgb, initial, cfg), f.floor)
    assert miou(after) > 0.97
    assert miou(after) > miou(before) + 0.1


def test_grabcut_leaves_trivial_masks():
    rgb = np.zeros((90, 160, 3), np.uint8)
    for m in (np.zeros((90, 160), np.uint8), np.ones((90, 160), np.uint8)):
        np.testing.assert_array_equal(grabcut_refine(rgb, m), m)


def test_boundary_is_the_uppermost_floor_row():
    m = np.zeros((90, 160), np.uint8)
    m[40:, :80] = 1
    m[70:, 80:100] = 1
    m[10:20, 100:] = 1  # a floating patch still counts: the uppermost floor pixel
    b = boundary(m)
    assert b.dtype == np.int32
    assert (b[:80] == 40).all() and (b[80:100] == 70).all() and (b[100:] == 10).all()
    m[:, 150:] = 0
    assert (boundary(m)[150:] == 90).all()


def test_label_frame_matches_ground_truth(frames):
    c = np.zeros(4, np.int64)
    err = []
    for f in frames:
        lab = label_frame(f.rgb, f.depth)
        c += confusion(lab.mask, f.floor)
        err.append(np.abs(lab.boundary - mask_boundary(f.floor)).mean())
    assert miou(c) > 0.98
    assert np.mean(err) < 1.0


def test_render_is_deterministic():
    a = render(world_seeds("train", 2), 2, seed=3)
    b = render(world_seeds("train", 2), 2, seed=3)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.floor, b.floor)
    assert list(a.world) == [0, 0, 1, 1]
