"""Offline learning from a site's logs: the gateway's journal and recordings, read from disk.

    fleet learner offline --data DATA --out DIR [--updates N] [--seed S]

The accepted episodes of the gateway's journal, in journal order, their recordings from the
gateway's blob store, turned into transitions by the same code as the online learner
(services.learner.transitions.of_recording, with the wheel scale of the version that drove each, from
the learner's journal); then SAC updates from the shipped networks, and the result exported as
DIR/policy.onnx, with the wheel scale of the recordings' motors (services.learner.calibration), and
DIR/sac.pt (which `fleet policy publish` takes). Needs no bus.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import torch
from tqdm import tqdm

from fleet.blobs import BlobStore
from fleet.errors import FleetError
from fleet.replay import read_events
from services.learner import calibration as C
from services.learner.export import export_onnx
from services.learner.observations import ObsSpec
from services.learner.online import PRETRAINED, load_sac
from services.learner.replay import ReplayBuffer
from services.learner.transitions import Transitions, of_recording


def wheel_scales(data: Path) -> dict[str, tuple[float, float]]:
    """The wheel scale of each version the site's learner published (none without its journal)."""
    journal = data / "learner" / "journal"
    if not journal.is_dir():
        return {}
    return {ev.body["version"]: tuple(ev.body.get("wheel_scale", (1.0, 1.0)))  # type: ignore[misc]
            for ev in read_events(journal) if ev.type == "version.trained"}


def logged_episodes(data: Path, spec: ObsSpec, residual_scale: float = 1.0
                    ) -> Iterator[tuple[str, Transitions | None, float | None]]:
    """(sha, transitions or None, the motors' gain ratio or None) of each accepted episode, in the
    gateway journal's order."""
    journal, blobs = data / "gateway" / "journal", BlobStore(data / "gateway" / "blobs")
    if not journal.is_dir():
        raise FleetError("not_found", f"no gateway journal under {data}; name a site's data folder (--data)")
    scales = wheel_scales(data)
    for ev in read_events(journal):
        if ev.type == "episode.accepted":
            blob = blobs.get(ev.body["sha"])
            scale = scales.get(ev.body["policy_version"], (1.0, 1.0))
            yield ev.body["sha"], of_recording(blob, spec, residual_scale, scale), C.recording_ratio(blob)


def logged_transitions(data: Path, spec: ObsSpec, residual_scale: float = 1.0) -> Iterator[tuple[str, Transitions]]:
    """(sha, transitions) of each accepted episode with any, in the gateway journal's order."""
    for sha, tr, _ in logged_episodes(data, spec, residual_scale):
        if tr is not None:
            yield sha, tr


def train(data: Path, out: Path, updates: int, seed: int = 0, progress: bool = True) -> dict:
    torch.manual_seed(seed)
    sac, spec = load_sac(PRETRAINED / "sac.pt")
    logged = list(logged_episodes(data, spec, sac.config.residual_scale))
    episodes = [(sha, t) for sha, t, _ in logged if t is not None]
    ratio = C.fleet_ratio([r for _, _, r in logged if r is not None], at_least=10)
    n = sum(len(t) for _, t in episodes)
    if n == 0:
        raise FleetError("not_found", f"no accepted policy episodes in {data}'s gateway journal to learn from")
    buffer = ReplayBuffer(n, spec.dim, seed=seed)
    for _, t in episodes:
        buffer.add(t)
    for _ in tqdm(range(updates), disable=not progress, unit="update"):
        sac.update(*buffer.sample(sac.config.batch_size))
    out.mkdir(parents=True, exist_ok=True)
    path = export_onnx(sac.actor, spec, out / "policy.onnx", "ours", version=f"offline-{len(episodes)}ep",
                       reverse_to_turn=sac.config.reverse_to_turn)
    scale = (1.0, 1.0) if ratio is None else C.wheel_scale(ratio)
    path.write_bytes(C.calibrated(path.read_bytes(), scale))
    torch.save({"sac": sac.checkpoint(), "obs": spec.__dict__}, out / "sac.pt")
    summary = {"episodes": len(episodes), "transitions": n, "updates": updates, "wheel_scale": list(scale),
               "out": str(out)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
