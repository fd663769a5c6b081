"""The fleet's labelled data as training frames, and backbones in the registry, over the bus.

`labelled_frames` reads one of the labeler's data sets (`dataset.show`): for each episode the
recording (`fleet/blob/<sha>`, the gateway's) and its label blob (the labeler's), the camera frames
that were labelled, scaled to the backbone's 90 x 160 where a device recorded another size (area
for RGB, nearest for masks). `FrameSet.world` numbers the episodes, so that a split by episode
keeps one episode's near-identical frames on one side.

`publish` sends an exported backbone to the registry as a `perception` version; `live_backbone`
fetches the live one (its description and ONNX bytes) through the public policy keys, as a robot does.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import zenoh

from bus import client, keys
from bus.errors import FleetError
from contracts.labels import LabelSet, frames_of
from services.perception.dataset import HEIGHT, WIDTH, FrameSet
from services.perception.export import SPEC


def labeler(session: zenoh.Session, command: str, body: dict[str, Any] | None = None) -> Any:
    return client.call(session, keys.command("labeler", command), body, timeout=30.0, retry_s=10.0)


def registry(session: zenoh.Session, command: str, body: dict[str, Any] | None = None, **kw: Any) -> Any:
    return client.call(session, keys.command("registry", command), body, timeout=30.0, retry_s=10.0, **kw)


def _fit(rgb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if rgb.shape[:2] == (HEIGHT, WIDTH):
        return rgb, mask
    return (cv2.resize(rgb, (WIDTH, HEIGHT), interpolation=cv2.INTER_AREA),
            cv2.resize(mask, (WIDTH, HEIGHT), interpolation=cv2.INTER_NEAREST))


def episode_frames(recording: bytes, labels: LabelSet) -> tuple[np.ndarray, np.ndarray]:
    """The labelled frames of one recording: rgb (n, 90, 160, 3) and their masks (n, 90, 160)."""
    f = frames_of(recording, int(labels.meta.get("stride", 1)))
    index = {int(t): i for i, t in enumerate(f.t_ns)}
    rgb, mask = [], []
    for t, m in zip(labels.t_ns, labels.mask, strict=True):
        i = index.get(int(t))
        if i is None:
            raise FleetError("corrupt", f"a label at t={int(t)} has no camera frame in recording "
                             f"{labels.meta.get('recording', '?')[:12]}")
        r, m2 = _fit(f.rgb[i], m)
        rgb.append(r)
        mask.append(m2)
    return np.stack(rgb), np.stack(mask).astype(np.uint8)


def labelled_frames(session: zenoh.Session, dataset: str = "all") -> tuple[FrameSet, dict[str, Any]]:
    """A labeler data set as a FrameSet (`floor` and `gt` both the auto labels) and its description."""
    ds = labeler(session, "dataset.show", {"name": dataset})
    sets = []
    for k, item in enumerate(ds["items"]):
        recording = client.fetch(session, keys.blob(item["recording"]))
        labels = LabelSet.from_bytes(client.fetch(session, keys.blob(item["labels"])))
        rgb, mask = episode_frames(recording, labels)
        sets.append(FrameSet(rgb, mask, mask, np.full(len(rgb), k, np.int64)))
    if not sets:
        raise FleetError("empty", f"data set {dataset!r} has no labelled episodes yet")
    return FrameSet.concat(sets), {k: v for k, v in ds.items() if k != "items"}


def split_by_episode(fs: FrameSet, val_fraction: float = 0.1, seed: int = 0) -> tuple[FrameSet, FrameSet]:
    """Train and validation frames, whole episodes on each side (at least one episode each where
    there are two or more)."""
    eps = np.unique(fs.world)
    rng = np.random.default_rng(seed)
    rng.shuffle(eps)
    n_val = max(1, round(len(eps) * val_fraction)) if len(eps) > 1 else 0
    val = np.isin(fs.world, eps[:n_val])
    pick = lambda m: FrameSet(fs.rgb[m], fs.floor[m], fs.gt[m], fs.world[m])  # noqa: E731
    return (pick(~val), pick(val)) if n_val else (fs, fs)


def publish(session: zenoh.Session, onnx: bytes, figures: dict[str, float], parent: str = "", episodes: int = 0,
            note: str = "", promote: bool = False) -> dict[str, Any]:
    """Publishes an exported backbone (services/perception/export.py) as a perception version."""
    body = {"kind": "perception", "spec": SPEC, "parent": parent, "episodes": episodes,
            "figures": {k: float(v) for k, v in figures.items()}, "note": note, "promote": promote}
    return registry(session, "publish", body, bulk=onnx)


def live_backbone(session: zenoh.Session) -> tuple[dict[str, Any], bytes] | None:
    """The live perception version and its ONNX bytes; None where none is live yet."""
    try:
        v = client.call(session, keys.public("live", "perception"), timeout=10.0, retry_s=5.0)
    except FleetError as e:
        if e.code == "not_found":
            return None
        raise
    return v, client.fetch(session, keys.public("model", v["sha"]))
