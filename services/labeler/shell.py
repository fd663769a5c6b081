"""The labeler process: follows the gateway's accepted episodes, labels their frames, serves labels.

A follower (bus.follower) reads the gateway's journal after the last gateway seq the labeler has
handled, as its own fold says (at start, whenever an `episode.accepted` is heard live, and every
RESYNC_S anyway: a lost live sample has no later one to reveal it), and for each accepted episode not
yet labelled (a failure is retried, RETRY_S doubling, before the episodes after it): fetches the
recording (`fleet/blob/<sha>`, the gateway answers), labels its frames (contracts/labels.py),
stores the label blob durably, and only then submits `label.record` (or `label.skip` with the
reason), which the shell's worker journals as `episode.labeled` / `episode.skipped`. A SIGKILL at
any point loses nothing: an episode whose event was not journalled is labelled again after the
restart, and the label blob, content-addressed, is the same one.

Commands (`fleet/cmd/labeler/...`): `datasets`, `dataset.show {name}`, `dataset.create {name?,
users?, note?}`, `episodes {user?}`, `status`. Label blobs: `fleet/blob/<sha>`.

    python -m services.labeler --data DATA [--depth-model midas.onnx] [--stride N]
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import zenoh

from bus import client, keys
from bus.blobs import BlobStore, sha256
from bus.envelope import Event
from bus.errors import FleetError
from bus.follower import Follower
from bus.journal import Journal
from bus.runner import service_main
from bus.service import ServiceShell
from bus.site import Site
from contracts.floor import LabelConfig, MonocularDepth
from contracts.gateway import GATEWAY, EpisodeAccepted
from contracts.labeler import RecordLabels, SkipLabels
from contracts.labels import DEFAULT_CONFIG, NoDepth, label_recording
from services.labeler.domain import DOMAIN, FOLLOWS, LabelerState

NAME = "labeler"
RESYNC_S = 10.0
RETRY_S = 2.0
FETCH_TIMEOUT_S = 60.0

log = logging.getLogger(NAME)


def label_body(ev: Event) -> dict[str, Any]:
    """The label.record (label.skip) body of the episode that an episode.accepted event names."""
    f = GATEWAY.decode_as(ev, EpisodeAccepted)
    return {"sha": f.sha, "user": f.user, "robot": f.robot, "request_id": f.request_id, "gateway_seq": ev.seq}


class LabelerShell(ServiceShell):
    def __init__(self, site: Site, session: zenoh.Session, depth_model: Path | None = None, stride: int = 1,
                 cfg: LabelConfig = DEFAULT_CONFIG):
        self.blobs = BlobStore(site.service_dir(NAME) / "blobs")
        super().__init__(NAME, DOMAIN, session, Journal.open(site.service_dir(NAME) / "journal", DOMAIN.stream))
        self.cfg = cfg
        self.stride = stride
        self.monocular = MonocularDepth(depth_model) if depth_model else None
        self.follower: Follower | None = None

    def start(self) -> None:
        super().start()
        self.serve_blobs(self.blobs)
        # made here, not in __init__: service_main hands the shell its `stop` after building it
        self.follower = Follower(self.session, FOLLOWS, self._handle, lambda: self.state.gateway_seq,
                                 types=(EpisodeAccepted.TYPE,), stop=self.stop, handler_errors="retry",
                                 resync_s=RESYNC_S, retry_s=RETRY_S, name=NAME).start()

    def close(self) -> None:
        if self.follower is not None:
            self.follower.close()
        super().close()

    # ---- the follower's handler -------------------------------------------------------------

    def _handle(self, ev: Event) -> None:
        body = label_body(ev)
        state: LabelerState = self.state
        if body["sha"] in state.episodes:  # labelled before a restart, or a journal page read twice
            return
        started = time.perf_counter()
        recording = client.fetch(self.session, keys.blob(body["sha"]), timeout=FETCH_TIMEOUT_S)
        if sha256(recording) != body["sha"]:
            raise FleetError("corrupt", f"recording {body['sha']} fetched with another hash; will retry")
        try:
            labels = label_recording(recording, body["sha"], self.cfg, self.monocular, self.stride)
        except NoDepth as e:
            self._submit(SkipLabels(**body, reason=str(e)))
            log.info("skipped episode %s of %s: %s", body["sha"][:12], body["user"], e)
            return
        except Exception as e:  # the recording itself is bad: retrying would fail again and block the rest
            log.exception("cannot label episode %s of %s; skipped", body["sha"][:12], body["user"])
            self._submit(SkipLabels(**body, reason=f"cannot label it: {type(e).__name__}: {e}"))
            return
        blob = labels.to_bytes()
        label_sha = self.blobs.put(blob)  # durable before the event that names it
        floor = labels.mask.reshape(len(labels), -1).mean(axis=1)
        self._submit(RecordLabels(
            **body, labels=label_sha, frames=len(labels), depth=labels.meta["depth"],
            floor_fraction=float(floor.mean()), boundary_mean=float(np.mean(labels.boundary))))
        log.info("labelled episode %s of %s: %d frames in %.2f s, label blob %s (%d bytes)", body["sha"][:12],
                 body["user"], len(labels), time.perf_counter() - started, label_sha[:12], len(blob))

    def _submit(self, body: RecordLabels | SkipLabels) -> Any:
        return self.submit(body, command_id=f"{body.NAME}.{body.sha[:40]}").result(timeout=60)


def main(argv: list[str] | None = None) -> int:
    cv2.setNumThreads(1)  # GrabCut and decoding on one core: the site's machine runs much else

    def add_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--depth-model", type=Path, default=None,
                       help="a monocular depth model (ONNX, e.g. MiDaS) on local disk, for recordings "
                            "without depth; never downloaded")
        p.add_argument("--stride", type=int, default=1, help="label every N-th camera frame")

    def build(site: Site, session: zenoh.Session, args: argparse.Namespace) -> ServiceShell:
        return LabelerShell(site, session, args.depth_model, max(1, args.stride))

    return service_main(NAME, build, add_args=add_args, argv=argv)
