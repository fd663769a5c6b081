"""The U-Net backbone: dice loss, shapes, a short training run that learns, ONNX equal to torch."""

import numpy as np
import onnx
import torch

from services.perception import metrics
from services.perception.dataset import FrameSet, render, world_seeds
from services.perception.export import COLUMN_INDEX, SPEC, DeployedBackbone, OnnxBackbone, export_onnx
from services.perception.unet import UNet, UNetConfig, dice_loss, evaluate, train


def test_dice_loss():
    g = torch.zeros(1, 1, 4, 4)
    g[..., 2:, :] = 1
    perfect = torch.where(g > 0, 50.0, -50.0)
    assert float(dice_loss(perfect, g, eps=0)) < 1e-6
    assert abs(float(dice_loss(-perfect, g, eps=0)) - 1) < 1e-6
    # Half the logits at 0 (p = 0.5) on the floor, sure outside: 1 - 2*4/(4 + 8) = 1/3.
    half = torch.where(g > 0, 0.0, -50.0)
    assert abs(float(dice_loss(half, g, eps=0)) - 1 / 3) < 1e-5


def test_unet_shapes_and_area_shrink():
    torch.manual_seed(0)
    m = UNet().eval()
    x = torch.rand(2, 3, 90, 160)
    assert m(x).shape == (2, 1, 90, 160)
    ref = torch.nn.functional.interpolate(x, size=(32, 64), mode="area")
    torch.testing.assert_close(m.shrink_rows @ x @ m.shrink_cols, ref, atol=1e-6, rtol=0)


def test_metrics():
    t = np.zeros((1, 90, 160), np.uint8)
    t[0, 45:] = 1
    assert metrics.figures(t, t) == {"miou": 1.0, "boundary_mae_px": 0.0, "frames": 1}
    p = np.zeros_like(t)
    p[0, 47:] = 1
    f = metrics.figures(p, t)
    assert f["boundary_mae_px"] == 2.0
    assert abs(f["miou"] - 0.5 * (43 / 45 + 45 / 47)) < 1e-9


def _small_sets() -> tuple[FrameSet, FrameSet]:
    return render(world_seeds("train", 4), 12, seed=0), render(world_seeds("val", 2), 4, seed=0)


def test_training_learns_the_floor():
    # 48 frames in batches of 4: 12 Adam steps per epoch. (With one step per epoch the batch norm
    # running statistics, which evaluation uses, are still far from the data's after a few epochs.)
    torch.set_num_threads(1)
    tr, va = _small_sets()
    untrained = evaluate(UNet(UNetConfig(seed=0)), va)["miou"]
    model, info = train(tr, va, UNetConfig(epochs=4, seed=0, batch=4, lr=3e-3), log=lambda line: None)
    hist = info["history"]
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert info["best_val_loss"] == min(h["val_loss"] for h in hist)
    figs = evaluate(model, va)  # validation worlds: never trained on
    assert figs["miou"] > 0.85 > untrained
    assert figs["boundary_mae_px"] < 6.0


def test_onnx_equals_torch(tmp_path):
    torch.manual_seed(0)
    unet = UNet().eval()
    # Non-trivial batch norm statistics, so that the exported graph's folding is exercised.
    for mod in unet.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.2, 0.2)
            mod.running_var.uniform_(0.5, 1.5)
    path = export_onnx(unet, tmp_path / "b.onnx", version="perception-v1")
    frames = render(world_seeds("eval", 2), 2, seed=0).rgb
    boundary, floor = OnnxBackbone(path)(frames)
    with torch.no_grad():
        tb, tf = DeployedBackbone(unet)(torch.from_numpy(frames).float() / 255)
    np.testing.assert_allclose(floor, tf.numpy(), atol=1e-5)
    # The boundary is a threshold of the probabilities: equal wherever no pixel sits at 0.5 +- 1e-5.
    np.testing.assert_allclose(boundary, tb.numpy(), atol=1e-6)
    assert boundary.shape == (4, 32) and floor.shape == (4, 90, 160)
    # The boundary output is the policy's definition: uppermost floor row / 90 of the 32 columns.
    masks = (tf.numpy() > 0.5).astype(np.uint8)
    np.testing.assert_allclose(boundary, metrics.boundaries(masks)[:, COLUMN_INDEX] / 90, atol=1e-6)
    m = onnx.load(str(path))
    meta = {p.key: p.value for p in m.metadata_props}
    assert meta["version"] == "perception-v1" and meta["input_hw"] == "32x64"
    assert [i.name for i in m.graph.input] == list(SPEC["inputs"])
    assert [o.name for o in m.graph.output] == list(SPEC["outputs"])
