"""Labelling one recording: its camera frames (and depth) in, one label blob out.

A recording (bus/recording.py) holds JPEG frames on `/camera/image` and, where the device has a
depth sensor (the sim robots with `--camera`), `/camera/depth` (foxglove.RawImage: `32FC1` metres or
`16UC1` millimetres, as ARCore gives it; bus/recording.py's `depth_msg` writes it and `decode_depth`
reads it, both re-exported here) at the same log times. Each frame is labelled from the depth recorded
with it (the nearest depth image within `DEPTH_MATCH_NS`), or, without recorded depth, from a monocular
depth model loaded from a local file (`autolabel.MonocularDepth`); a recording with neither is not
labelled (`NoDepth`).

The label blob is an .npz (content-addressed in the labeler's blob store):

    t_ns      (n,)        int64   the log time of each labelled frame in the recording
    mask      (n, h, ceil(w/8)) uint8  the floor masks, np.packbits along the rows' pixels
    boundary  (n, w)      int16   uppermost floor row per column (h where none)
    shape     (2,)        int64   h, w
    meta      ()          str     JSON: recording sha, depth source, label config
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from bus.recording import decode_depth, depth_msg, messages  # the depth messages are the recording's contract
from contracts.floor import LabelConfig, label_frame, label_inverse

DEFAULT_CONFIG = LabelConfig()
DEPTH_MATCH_NS = 50_000_000  # a depth image labels the frame it was taken with: within 50 ms

__all__ = ["DEFAULT_CONFIG", "DEPTH_MATCH_NS", "Frames", "LabelSet", "NoDepth", "decode_depth", "decode_jpeg",
           "depth_msg", "frames_of", "label_recording"]


class NoDepth(Exception):
    """The recording has camera frames but no depth, and no monocular depth model is configured."""


def decode_jpeg(msg: dict[str, Any]) -> np.ndarray:
    """A `/camera/image` message -> RGB (h, w, 3) uint8."""
    bgr = cv2.imdecode(np.frombuffer(base64.b64decode(msg["data"]), np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("a camera frame is not a decodable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@dataclass
class Frames:
    t_ns: np.ndarray  # (n,) int64
    rgb: list[np.ndarray]  # (h, w, 3) uint8 each
    depth: list[np.ndarray | None]  # metric depth per frame, None where none was recorded near it


def frames_of(recording: bytes, stride: int = 1) -> Frames:
    """Every `stride`-th camera frame of a recording, with the depth recorded nearest to it."""
    images: list[tuple[int, dict]] = []
    depths: list[tuple[int, dict]] = []
    for topic, t, msg in messages(recording, topics=["/camera/image", "/camera/depth"]):
        (images if topic == "/camera/image" else depths).append((t, msg))
    images = images[::max(1, stride)]
    dt = np.array([t for t, _ in depths], np.int64)
    rgb, depth = [], []
    for t, msg in images:
        rgb.append(decode_jpeg(msg))
        d = None
        if len(dt):
            i = int(np.argmin(np.abs(dt - t)))
            if abs(int(dt[i]) - t) <= DEPTH_MATCH_NS:
                d = decode_depth(depths[i][1])
                if d.shape != rgb[-1].shape[:2]:
                    d = cv2.resize(d, (rgb[-1].shape[1], rgb[-1].shape[0]), interpolation=cv2.INTER_NEAREST)
        depth.append(d)
    return Frames(np.array([t for t, _ in images], np.int64), rgb, depth)


@dataclass
class LabelSet:
    t_ns: np.ndarray  # (n,) int64
    mask: np.ndarray  # (n, h, w) uint8
    boundary: np.ndarray  # (n, w) int16
    meta: dict[str, Any]

    def __len__(self) -> int:
        return len(self.t_ns)

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        h, w = self.mask.shape[1:] if len(self) else self.meta.get("shape", (0, 0))
        np.savez_compressed(buf, t_ns=self.t_ns, mask=np.packbits(self.mask.astype(bool), axis=-1),
                            boundary=self.boundary.astype(np.int16), shape=np.array([h, w], np.int64),
                            meta=np.array(json.dumps(self.meta, sort_keys=True)))
        return buf.getvalue()

    @staticmethod
    def from_bytes(data: bytes) -> LabelSet:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            h, w = (int(x) for x in z["shape"])
            mask = np.unpackbits(z["mask"], axis=-1, count=w).astype(np.uint8) if len(z["t_ns"]) else \
                np.zeros((0, h, w), np.uint8)
            return LabelSet(z["t_ns"], mask, z["boundary"], json.loads(str(z["meta"])))


def label_recording(recording: bytes, sha: str = "", cfg: LabelConfig = DEFAULT_CONFIG,
                    monocular: Callable[[np.ndarray], np.ndarray] | None = None, stride: int = 1) -> LabelSet:
    """Labels the frames of one recording; raises NoDepth where a frame has no depth and there is no
    monocular model, ValueError for a recording without camera frames."""
    f = frames_of(recording, stride)
    if not f.rgb:
        raise ValueError("the recording has no camera frames")
    if monocular is None and any(d is None for d in f.depth):
        missing = sum(d is None for d in f.depth)
        raise NoDepth(f"{missing} of {len(f.rgb)} frames have no recorded depth and no monocular depth model "
                      "is configured (--depth-model)")
    masks, bounds, sources = [], [], set()
    for rgb, depth in zip(f.rgb, f.depth, strict=True):
        if depth is not None:
            lab = label_frame(rgb, depth, cfg)
            sources.add("recorded")
        else:
            lab = label_inverse(rgb, monocular(rgb), cfg)  # type: ignore[misc]
            sources.add("monocular")
        masks.append(lab.mask)
        bounds.append(lab.boundary)
    meta = {"recording": sha, "depth": "+".join(sorted(sources)), "config": asdict(cfg), "stride": stride}
    return LabelSet(f.t_ns, np.stack(masks), np.stack(bounds).astype(np.int16), meta)
