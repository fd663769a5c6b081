"""The perception backbone: a light U-Net that segments the floor (paper, supplementary IV-A).

The camera's 90 x 160 RGB image is scaled down to 32 x 64 (area interpolation, inside the model),
the U-Net gives floor logits at 32 x 64, and those are scaled back up to 90 x 160 (bilinear) so
that the mask and the boundary are measured where the policy reads them. Trained with the dice
loss and Adam for 50 epochs; the checkpoint with the best validation loss is kept.

Training on rendered worlds, with figures on held-out ones: services/perception/train.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from services.perception import metrics
from services.perception.dataset import HEIGHT, WIDTH, FrameSet
from services.perception.fit import fit

INPUT_HW = (32, 64)


@dataclass(frozen=True)
class UNetConfig:
    base: int = 8  # channels of the first level, doubled per level: ~1 ms per frame on one core (bench)
    depth: int = 3  # 32x64 -> 16x32 -> 8x16 -> 4x8
    epochs: int = 50
    batch: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.0
    flip: bool = True  # horizontal flips (the floor is symmetric under them)
    seed: int = 0


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


def _area_matrix(n_in: int, n_out: int) -> torch.Tensor:
    """[n_out, n_in]: row i averages the inputs of output i's bin (adaptive average pooling)."""
    return F.adaptive_avg_pool1d(torch.eye(n_in).unsqueeze(0), n_out)[0].T.contiguous()


class UNet(nn.Module):
    """Image [n, 3, 90, 160] in [0, 1] -> floor logits [n, 1, 90, 160]."""

    def __init__(self, cfg: UNetConfig = UNetConfig()):
        super().__init__()
        ch = [cfg.base * 2**i for i in range(cfg.depth + 1)]
        self.down = nn.ModuleList([_block(3, ch[0])] + [_block(ch[i], ch[i + 1]) for i in range(cfg.depth)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(ch[i + 1], ch[i], 2, stride=2) for i in reversed(range(cfg.depth))])
        self.merge = nn.ModuleList([_block(2 * ch[i], ch[i]) for i in reversed(range(cfg.depth))])
        self.head = nn.Conv2d(ch[0], 1, 1)
        # ImageNet-free normalisation: the camera's [0, 1] to roughly zero mean.
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))
        # Area down-scaling 90 x 160 -> 32 x 64 as two matrices (rows, columns): the same numbers as
        # F.interpolate(mode="area"), which ONNX cannot export for these non-integer factors.
        self.register_buffer("shrink_rows", _area_matrix(HEIGHT, INPUT_HW[0]), persistent=False)
        self.register_buffer("shrink_cols", _area_matrix(WIDTH, INPUT_HW[1]).T.contiguous(), persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = self.shrink_rows @ image @ self.shrink_cols - self.mean
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        for up, merge, skip in zip(self.up, self.merge, reversed(skips[:-1]), strict=True):
            x = merge(torch.cat([up(x), skip], 1))
        return F.interpolate(self.head(x), size=(HEIGHT, WIDTH), mode="bilinear", align_corners=False)


def dice_loss(logits: torch.Tensor, target: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """1 - 2 |P * G| / (|P| + |G|) over the batch, P the floor probabilities (paper IV-A)."""
    p = torch.sigmoid(logits).flatten()
    g = target.flatten().to(p.dtype)
    return 1 - (2 * (p * g).sum() + eps) / (p.sum() + g.sum() + eps)


def to_tensor(rgb: np.ndarray) -> torch.Tensor:
    """(n, h, w, 3) uint8 -> (n, 3, h, w) float32 in [0, 1]."""
    return torch.from_numpy(rgb).permute(0, 3, 1, 2).float().div_(255)


@torch.no_grad()
def predict(model: nn.Module, rgb: np.ndarray, batch: int = 256) -> np.ndarray:
    """Floor masks (n, 90, 160) uint8 of RGB frames (n, 90, 160, 3) uint8."""
    model.eval()
    out = [(model(to_tensor(rgb[i:i + batch])) > 0).squeeze(1).to(torch.uint8).numpy()
           for i in range(0, len(rgb), batch)]
    return np.concatenate(out) if out else np.zeros((0, HEIGHT, WIDTH), np.uint8)


@torch.no_grad()
def validation_loss(model: nn.Module, data: FrameSet, batch: int = 256) -> float:
    model.eval()
    total = 0.0
    for i in range(0, len(data), batch):
        x, y = to_tensor(data.rgb[i:i + batch]), torch.from_numpy(data.floor[i:i + batch]).unsqueeze(1)
        total += float(dice_loss(model(x), y)) * len(x)
    return total / max(len(data), 1)


def train(train_set: FrameSet, val_set: FrameSet, cfg: UNetConfig = UNetConfig(), log=print) -> tuple[UNet, dict]:
    """Adam on the dice loss; returns the model at its best validation loss and the history."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = UNet(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    x_all, y_all = to_tensor(train_set.rgb), torch.from_numpy(train_set.floor).unsqueeze(1)

    def batch_losses():
        order = torch.from_numpy(rng.permutation(len(train_set)))
        for i in range(0, len(order), cfg.batch):
            idx = order[i:i + cfg.batch]
            x, y = x_all[idx], y_all[idx]
            if cfg.flip:
                flip = torch.from_numpy(rng.random(len(idx)) < 0.5)
                x[flip], y[flip] = x[flip].flip(-1), y[flip].flip(-1)
            yield dice_loss(model(x), y)

    return model, fit(model, opt, cfg.epochs, batch_losses, lambda m: validation_loss(m, val_set), log)


def evaluate(model: nn.Module, test_set: FrameSet) -> dict[str, float]:
    """mIoU and boundary MAE against the simulator's ground truth."""
    return metrics.figures(predict(model, test_set.rgb), test_set.gt)
