"""Offline learning from a site's logs: the gateway's journal and recordings, read from disk.

    fleet learner offline --data DATA --out DIR [--updates N] [--seed S]
    fleet learner motors --data DATA [--json] [--calibrate IN.onnx --out OUT.onnx]

The accepted episodes of the gateway's journal, in journal order, their recordings from the
gateway's blob store, turned into transitions by the same code as the online learner
(services.learner.transitions.of_recording, with the wheel scale of the version that drove each, from
the learner's journal); then SAC updates from the shipped networks, and the result exported as
DIR/policy.onnx, with the wheel scale of the recordings' motors (services.learner.calibration), and
DIR/sac.pt (which `fleet policy publish` takes). `motors`: the fleet's and each robot's wheel gain
ratio from the same recordings, and a model calibrated with the fleet's. Needs no bus.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from bus.blobs import BlobStore
from bus.errors import FleetError
from bus.journal import read_events
from bus.progress import bar as progress_bar
from contracts import motors as M
from contracts.gateway import GATEWAY, EpisodeAccepted
from contracts.learner import LEARNER, VersionTrained
from contracts.policy.observations import ObsSpec
from services.learner import PRETRAINED
from services.learner import calibration as C
from services.learner.export import export_onnx
from services.learner.online import load_sac
from services.learner.replay import ReplayBuffer
from services.learner.transitions import Returns, Transitions, of_recording


def wheel_scales(data: Path) -> dict[str, tuple[float, float]]:
    """The wheel scale of each version the site's learner published (none without its journal)."""
    journal = data / "learner" / "journal"
    if not journal.is_dir():
        return {}
    trained = (LEARNER.read(ev, VersionTrained) for ev in read_events(journal))
    return {v.version: v.scale for v in trained if v is not None}


def accepted_recordings(data: Path) -> Iterator[tuple[EpisodeAccepted, bytes]]:
    """(episode.accepted, recording) of each accepted episode, in the gateway journal's order."""
    journal, blobs = data / "gateway" / "journal", BlobStore(data / "gateway" / "blobs")
    if not journal.is_dir():
        raise FleetError("not_found", f"no gateway journal under {data}; name a site's data folder (--data)")
    for ev in read_events(journal):
        if (ep := GATEWAY.read(ev, EpisodeAccepted)) is not None:
            yield ep, blobs.get(ep.sha)


def logged_episodes(data: Path, spec: ObsSpec, returns: Returns | None = None
                    ) -> Iterator[tuple[str, Transitions | None, float | None]]:
    """(sha, transitions or None, the motors' gain ratio or None) of each accepted episode, in the
    gateway journal's order."""
    scales = wheel_scales(data)
    for ep, blob in accepted_recordings(data):
        scale = scales.get(ep.policy_version, (1.0, 1.0))
        yield ep.sha, of_recording(blob, spec, returns, scale), C.recording_ratio(blob)


def motors(data: Path, at_least: int = M.MIN_EPISODES) -> dict[str, Any]:
    """The site's motors from its accepted recordings: the left / right gain ratio of the fleet and of
    each robot (median of its episodes'), and the fleet's wheel scale once `at_least` episodes measured it."""
    by_robot: dict[str, list[float | None]] = {}
    for ep, blob in accepted_recordings(data):
        by_robot.setdefault(ep.robot, []).append(C.recording_ratio(blob))
    ratio, measured = M.motors({robot: [r for r in rs if r is not None] for robot, rs in by_robot.items()}, at_least)
    robots = {robot: {"episodes": len(by_robot[robot]), **m} for robot, m in measured.items()}
    return {"episodes": sum(len(rs) for rs in by_robot.values()),
            "measured": sum(m["measured"] for m in measured.values()), "ratio": ratio,
            "wheel_scale": None if ratio is None else list(C.wheel_scale(ratio)), "robots": robots}


def logged_transitions(data: Path, spec: ObsSpec, returns: Returns | None = None) -> Iterator[tuple[str, Transitions]]:
    """(sha, transitions) of each accepted episode with any, in the gateway journal's order."""
    for sha, tr, _ in logged_episodes(data, spec, returns):
        if tr is not None:
            yield sha, tr


def train(data: Path, out: Path, updates: int, seed: int = 0, progress: bool = True) -> dict:
    torch.manual_seed(seed)
    sac, spec = load_sac(PRETRAINED / "sac.pt")
    logged = list(logged_episodes(data, spec, sac.config.returns()))
    episodes = [(sha, t) for sha, t, _ in logged if t is not None]
    ratio = M.fleet_ratio([r for _, _, r in logged if r is not None], at_least=M.MIN_EPISODES)
    n = sum(len(t) for _, t in episodes)
    if n == 0:
        raise FleetError("not_found", f"no accepted policy episodes in {data}'s gateway journal to learn from")
    buffer = ReplayBuffer(n, spec.dim, seed=seed)
    for _, t in episodes:
        buffer.add(t)
    for _ in progress_bar(iterable=range(updates), disable=not progress, unit="update"):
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
