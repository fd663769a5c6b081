"""The automatic labelling pipeline of the paper (supplementary IV-A), as pure functions.

    depth -> inverse depth -> y-gradient threshold (initial floor mask) -> GrabCut on the RGB image
          -> floor mask -> boundary per column (uppermost floor row; image height where none)

Why inverse depth: a level camera at height h sees the floor at row v with inverse depth
(v - cy) / (h * fy), so the floor's y-gradient of inverse depth is one constant over the whole
floor, a vertical surface's is 0, and a monocular model (MiDaS) outputs relative inverse depth in
the first place. The threshold is relative to the floor's own gradient (a high percentile of the
positive gradients), so it needs neither the camera height nor the depth's scale.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class LabelConfig:
    # Floor where the y-gradient of inverse depth is between these fractions of the floor's
    # gradient: below, vertical surfaces (0); above, depth discontinuities (top edges of walls).
    grad_low: float = 0.5
    grad_high: float = 2.0
    floor_percentile: float = 90.0  # of positive gradients: the floor's gradient (the floor dominates them)
    max_depth: float = 50.0  # m; beyond (no return, sky) inverse depth is 0
    smooth_sigma: float = 1.0  # px; Gaussian blur of inverse depth before the gradient (sensor noise)
    open_px: int = 1  # opening radius that removes single-row streaks at depth edges
    # GrabCut trimap: pixels this far inside the initial mask are sure floor, this far outside sure not.
    sure_px: int = 3
    grabcut_iters: int = 3
    seed: int = 0  # GrabCut's GMM initialisation uses OpenCV's RNG


def inverse_depth(depth: np.ndarray, max_depth: float = 50.0) -> np.ndarray:
    """Metric depth (m) -> inverse depth (1/m), 0 where there is no valid depth."""
    d = depth.astype(np.float32)
    valid = np.isfinite(d) & (d > 0) & (d < max_depth)
    return np.where(valid, 1.0 / np.where(valid, d, 1.0), 0.0).astype(np.float32)


def gradient_mask(inv_depth: np.ndarray, cfg: LabelConfig = LabelConfig()) -> np.ndarray:
    """The initial floor mask (uint8 0/1) from a threshold on the y-gradient of inverse depth,
    kept only where it is connected to the bottom row (the floor the robot stands on)."""
    inv = inv_depth.astype(np.float32)
    if cfg.smooth_sigma > 0:
        inv = cv2.GaussianBlur(inv, (0, 0), cfg.smooth_sigma)
    g = np.zeros_like(inv)
    g[1:-1] = 0.5 * (inv[2:] - inv[:-2])  # central difference, + = nearer going down
    g[-1] = g[-2]  # no row below the last: it takes the gradient of the row above (blur reflects there)
    positive = g[g > 0]
    if positive.size == 0:
        return np.zeros(inv_depth.shape, np.uint8)
    ref = float(np.percentile(positive, cfg.floor_percentile))
    mask = ((g >= cfg.grad_low * ref) & (g <= cfg.grad_high * ref)).astype(np.uint8)
    if cfg.open_px:
        k = cv2.getStructuringElement(cv2.MORPH_RECT, (1, 2 * cfg.open_px + 1))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)
    return _connected_to_bottom(mask)


def _connected_to_bottom(mask: np.ndarray) -> np.ndarray:
    n, labels = cv2.connectedComponents(mask, connectivity=4)
    if n <= 1:
        return mask
    keep = np.unique(labels[-1][labels[-1] > 0])
    return np.isin(labels, keep).astype(np.uint8)


def grabcut_refine(rgb: np.ndarray, mask: np.ndarray, cfg: LabelConfig = LabelConfig()) -> np.ndarray:
    """GrabCut (OpenCV) initialised from a mask: its eroded core is sure floor, the far outside sure
    background, the band between probable; returns the refined mask (uint8 0/1). An empty or full
    initial mask has nothing to separate and is returned as it is."""
    if mask.min() == mask.max():
        return mask.astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.sure_px + 1, 2 * cfg.sure_px + 1))
    sure_fg = cv2.erode(mask, k)
    maybe = cv2.dilate(mask, k)
    trimap = np.full(mask.shape, cv2.GC_BGD, np.uint8)
    trimap[maybe > 0] = cv2.GC_PR_BGD
    trimap[mask > 0] = cv2.GC_PR_FGD
    trimap[sure_fg > 0] = cv2.GC_FGD
    if not (trimap == cv2.GC_FGD).any() or not (trimap == cv2.GC_BGD).any():
        return mask.astype(np.uint8)
    cv2.setRNGSeed(cfg.seed)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    cv2.grabCut(bgr, trimap, None, bgd, fgd, cfg.grabcut_iters, cv2.GC_INIT_WITH_MASK)
    out = ((trimap == cv2.GC_FGD) | (trimap == cv2.GC_PR_FGD)).astype(np.uint8)
    return _connected_to_bottom(out)


def boundary(mask: np.ndarray) -> np.ndarray:
    """Uppermost floor row per column (int32; the mask height where a column has no floor), the
    same definition as the simulator's ground truth (sim.render.mask_boundary)."""
    any_floor = mask.any(axis=0)
    return np.where(any_floor, mask.argmax(axis=0), mask.shape[0]).astype(np.int32)


@dataclass(frozen=True)
class Label:
    initial: np.ndarray  # (h, w) uint8, the gradient-threshold mask
    mask: np.ndarray  # (h, w) uint8, after GrabCut
    boundary: np.ndarray  # (w,) int32


def label_frame(rgb: np.ndarray, depth: np.ndarray, cfg: LabelConfig = LabelConfig()) -> Label:
    """One frame: RGB (h, w, 3) uint8 and metric depth (h, w) in m."""
    return label_inverse(rgb, inverse_depth(depth, cfg.max_depth), cfg)


def label_inverse(rgb: np.ndarray, inv_depth: np.ndarray, cfg: LabelConfig = LabelConfig()) -> Label:
    """One frame from relative inverse depth (what a monocular depth model outputs)."""
    initial = gradient_mask(inv_depth, cfg)
    mask = grabcut_refine(rgb, initial, cfg)
    return Label(initial, mask, boundary(mask))


class MonocularDepth:
    """A monocular depth model (e.g. MiDaS exported to ONNX) from a local file, never downloaded:
    input [1, 3, H, W] float32 RGB normalised by ImageNet's mean and std, output relative inverse
    depth [1, H', W'] (or [1, 1, H', W']), resized back to the image."""

    MEAN = np.array([0.485, 0.456, 0.406], np.float32)
    STD = np.array([0.229, 0.224, 0.225], np.float32)

    def __init__(self, path: Path):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        inp = self.session.get_inputs()[0]
        self.input = inp.name
        h, w = inp.shape[2], inp.shape[3]
        self.size = (int(w), int(h)) if isinstance(h, int) and isinstance(w, int) else (256, 256)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        x = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        x = ((x - self.MEAN) / self.STD).transpose(2, 0, 1)[None]
        out = np.asarray(self.session.run(None, {self.input: x})[0], np.float32).reshape(x.shape[2], x.shape[3])
        return cv2.resize(out, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)
