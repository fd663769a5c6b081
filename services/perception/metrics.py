"""Figures of a floor segmentation: mIoU and the floor boundary's mean absolute error.

mIoU is the mean over the two classes (floor, not floor) of IoU = TP / (TP + FP + FN), with the
counts summed over the whole set. Boundary MAE is |predicted - true| uppermost floor row, in pixels
of the 90 x 160 camera image, averaged over all 160 columns of every frame (a column without floor
has row 90), so it is the error of the boundary that the policy reads (32 of those columns).
"""

from __future__ import annotations

import numpy as np

from contracts.floor import boundary


def confusion(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """[tp, fp, fn, tn] of floor masks (any shape, 0/1)."""
    p, t = pred.astype(bool), true.astype(bool)
    return np.array([(p & t).sum(), (p & ~t).sum(), (~p & t).sum(), (~p & ~t).sum()], np.int64)


def miou(counts: np.ndarray) -> float:
    tp, fp, fn, tn = (float(c) for c in counts)
    floor = tp / max(tp + fp + fn, 1.0)
    other = tn / max(tn + fn + fp, 1.0)
    return 0.5 * (floor + other)


def boundaries(masks: np.ndarray) -> np.ndarray:
    """(n, h, w) masks -> (n, w) uppermost floor rows."""
    return np.stack([boundary(m) for m in masks]) if len(masks) else np.zeros((0, masks.shape[-1]), np.int32)


def boundary_mae(pred: np.ndarray, true: np.ndarray) -> float:
    """Masks (n, h, w) -> mean |row error| in pixels over all columns."""
    return float(np.abs(boundaries(pred).astype(np.float64) - boundaries(true)).mean())


def figures(pred: np.ndarray, true: np.ndarray) -> dict[str, float]:
    return {"miou": miou(confusion(pred, true)), "boundary_mae_px": boundary_mae(pred, true), "frames": len(pred)}
