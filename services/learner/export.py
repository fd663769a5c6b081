"""Export: one ONNX model per policy, the unicycle model inside the graph, deterministic. The file
carries its whole contract (contracts.policy.model_contract.PolicyContract: metadata and doc string),
and a robot runs it with what that contract `requires` beside it: the tracked pose toward the goal,
the history of HISTORY frames, the features (the perception backbone's boundary, or depth rays),
and, for a policy trained toward waypoints (obs_toward), the waypoint guide with the config in its
metadata `waypoints`. robots/app/policy.py reads the contract and refuses a model it cannot serve.

  input   obs     [N, obs_dim] float32, the stacked observation of contracts.policy.observations:
                  HISTORY frames oldest first, a frame = [goal distance m (clipped to 5),
                  goal angle rad (+ = left), features...]; obs_dim = HISTORY * (2 + features)
  output  wheels  [N, 2] float32 in [-1, 1], (left, right) =
                  clip(unicycle(angle of the newest frame) + actor residual, -1, 1); a policy with
                  reverse_to_turn (metadata) never drives backwards: a negative forward speed
                  is turned into turning toward the goal (unicycle_policy.command); a version the
                  online learner calibrated multiplies that by its wheel_scale (metadata "left,right",
                  services.learner.calibration), its fleet's motors evened out

The model's metadata (onnx metadata_props) says which observation it expects: obs_kind
(boundary | rays), obs_features, history, angle_index, obs_toward (goal | waypoints: whether its
goal features point at the goal or at the robot's own waypoints, as it was trained and as every
driver then runs it; contracts.policy.observations), plus the policy's name and version (never
empty: an export given none is named by its weights, bus.onnx_export.weights_id), and the contract's
keys (contract, inputs, outputs, requires, inside, camera, columns, waypoints).
`OnnxPolicy` runs a file with onnxruntime, as `fleet eval` does.

    python -m services.learner.export --checkpoint RUN/best.pt --out services/learner/pretrained/policy.onnx
    python -m services.learner.export --restamp services/learner/pretrained/policy.onnx   # the contract only
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from bus import onnx_export
from contracts.policy.model_contract import PolicyContract
from contracts.policy.observations import ObsSpec
from contracts.policy.waypoints import config_for
from services.learner import evaluate as E
from services.learner.pretrain import PretrainConfig, command_of
from services.learner.sac import Actor, SACConfig
from sim.envspec import split_seeds


class DeployedPolicy(nn.Module):
    """What the ONNX graph computes: the unicycle (eq. 1) plus the deterministic residual, as
    unicycle_policy.command."""

    def __init__(self, actor: Actor, spec: ObsSpec, reverse_to_turn: bool = False) -> None:
        super().__init__()
        self.actor = actor
        self.angle_index = spec.angle_index
        self.reverse_to_turn = reverse_to_turn

    def forward(self, obs: Tensor) -> Tensor:
        a = obs[:, self.angle_index]
        c, s = torch.cos(a), torch.sin(a)
        base = torch.stack((c - s, c + s), dim=-1) / math.sqrt(2.0)
        w = torch.clamp(base + self.actor.deterministic(obs), -1.0, 1.0)
        if not self.reverse_to_turn:
            return w
        f, t = (w[:, 0] + w[:, 1]) / 2, (w[:, 1] - w[:, 0]) / 2
        t = t + torch.sign(a) * torch.clamp(-f, min=0.0)
        f = torch.clamp(f, min=0.0)
        return torch.clamp(torch.stack((f - t, f + t), dim=-1), -1.0, 1.0)


def actor_of(checkpoint: dict) -> tuple[Actor, ObsSpec, SACConfig]:
    """The actor, observation spec and SAC config of a pretrain checkpoint (best.pt / latest.pt)."""
    sac = checkpoint["sac"]
    cfg = SACConfig(**sac["config"])
    spec = spec_of(checkpoint)
    actor = Actor(sac["obs_dim"], cfg.hidden, cfg.residual_scale)
    prefix = "actor."
    actor.load_state_dict({k[len(prefix):]: v for k, v in sac["model"].items() if k.startswith(prefix)})
    return actor.eval(), spec, cfg


def spec_of(checkpoint: dict) -> ObsSpec:
    """The observation of a checkpoint: its run's (pretrain's checkpoints carry the run's config), or
    the one saved with it (a shipped sac.pt, the online and offline learners' checkpoints)."""
    if "config" in checkpoint:
        return PretrainConfig.from_saved(checkpoint["config"]).obs_spec()
    return ObsSpec(**checkpoint["obs"])


def export_onnx(actor: Actor, spec: ObsSpec, out: Path, name: str = "ours", version: str = "",
                reverse_to_turn: bool = False) -> Path:
    """The deployed policy at `out`, its contract in its metadata and doc string (`version` "": named by
    its weights, so that every file has one)."""
    deployed = DeployedPolicy(actor, spec, reverse_to_turn)
    contract = PolicyContract.of(spec, name, version or f"{name}-{onnx_export.weights_id(deployed)}", reverse_to_turn)
    return onnx_export.export(deployed, torch.zeros(1, spec.dim), out, ["obs"], ["wheels"], contract.metadata(),
                              contract.doc())


def restamp(path: Path) -> Path:
    """A policy file already exported, its metadata and doc string rewritten with its whole contract
    (what it had: name, version, observation, output stage, wheel scale), the graph untouched."""
    old = PolicyContract.read(onnx_export.metadata_of(path))
    contract = PolicyContract.of(old.spec, old.name, old.version, old.reverse_to_turn, old.wheel_scale)
    return onnx_export.restamp(path, contract.metadata(), contract.doc())


class OnnxPolicy:
    """An exported policy, run with onnxruntime: obs [N, obs_dim] -> wheels [N, 2]."""

    def __init__(self, path: Path | str) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1  # one observation per step: threads only add overhead
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        self.name = meta.get("policy", Path(path).stem)
        self.spec = ObsSpec.from_metadata(meta)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.session.run(["wheels"], {"obs": np.asarray(obs, np.float32)})[0]


class CheckpointPolicy:
    """A pretraining checkpoint's deterministic policy, as its ONNX export would run it."""

    def __init__(self, path: Path | str) -> None:
        actor, self.spec, cfg = actor_of(torch.load(path, weights_only=False))
        self._deployed = DeployedPolicy(actor, self.spec, cfg.reverse_to_turn)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self._deployed(torch.from_numpy(np.asarray(obs, np.float32))).numpy()


def ship(checkpoint: Path, out: Path, name: str = "ours", episodes: int = 100,
         reverse_to_turn: bool | None = None) -> dict:
    """The shipped form of a pretrain checkpoint in `out`: policy.onnx, sac.pt (actor, critics and
    temperature, without optimiser state: online fine-tuning starts from a trained critic) and
    meta.json (the command and seed that trained it, its steps and wall time, and its
    figures on `episodes` eval-split worlds, measured here on the exported ONNX model).

    `checkpoint` is a run's best.pt (or any of its checkpoints), or a shipped sac.pt with its
    meta.json beside it, shipped again (its training record kept). `reverse_to_turn` sets the
    output stage (SACConfig.reverse_to_turn) in place of the checkpoint's."""
    ckpt = torch.load(checkpoint, weights_only=False)
    shipped = checkpoint.parent / "meta.json"
    again = checkpoint.name == "sac.pt" and shipped.exists()
    record = _training_record(json.loads(shipped.read_text())) if again else _run_record(ckpt, checkpoint)
    if reverse_to_turn is not None:
        ckpt["sac"]["config"] = {**ckpt["sac"]["config"], "reverse_to_turn": reverse_to_turn}
    actor, spec, cfg = actor_of(ckpt)
    out.mkdir(parents=True, exist_ok=True)
    version = f"{name}-pretrain-seed{record['seed']}-step{ckpt['step']}" + "-reverse-to-turn" * cfg.reverse_to_turn
    onnx_path = export_onnx(actor, spec, out / "policy.onnx", name, version, cfg.reverse_to_turn)
    torch.save({"sac": {k: ckpt["sac"][k] for k in ("config", "obs_dim", "model")}, "obs": spec.__dict__,
                "step": ckpt["step"]}, out / "sac.pt")
    seeds = split_seeds("eval", episodes)
    flag = {None: "", True: " --reverse-to-turn", False: " --no-reverse-to-turn"}[reverse_to_turn]
    meta = {"policy": name, **record, "ship_command": f"fleet learner ship --checkpoint {checkpoint} --out {out}{flag}",
            "sac": cfg.__dict__, "obs": spec.__dict__,
            "eval": E.evaluate(OnnxPolicy(onnx_path), spec, seeds, waypoints=config_for(spec)),
            "eval_seeds": f"eval split {seeds[0]}..{seeds[-1]}",
            "eval_command": f"fleet eval --policy {onnx_path} --episodes {episodes} --seed 0 --json"}
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


#: meta.json's keys that say how a policy was trained (the rest it measures, or says what it is)
TRAINING_RECORD = ("command", "seed", "steps_requested", "steps", "run_steps", "wall_s", "validation_0.9_reached",
                   "validation", "init", "wall_s_with_init")


def _training_record(meta: dict) -> dict:
    """The keys of a shipped policy's meta.json that say how it was trained."""
    return {k: v for k, v in meta.items() if k in TRAINING_RECORD}


def _run_record(ckpt: dict, checkpoint: Path) -> dict:
    """How a run's checkpoint was trained: its command and seed, its steps and wall time."""
    run = checkpoint.parent
    # the config and wall time of the run, from the checkpoint or, for checkpoints that lack
    # them, from the run's latest.pt and progress.jsonl
    last = torch.load(run / "latest.pt", weights_only=False)
    cfg = PretrainConfig.from_saved(ckpt.get("config") or last["config"])
    rows = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    wall = ckpt.get("wall_s") or next(r["wall_s"] for r in rows if r["step"] == ckpt["step"])
    record = {
        "command": command_of(cfg, str(run)),
        "seed": cfg.seed,
        "steps_requested": cfg.steps,
        "steps": ckpt["step"],  # of the shipped checkpoint, the run's best on validation worlds
        "run_steps": last["step"],  # where the run was when this was shipped
        "wall_s": wall,
        # the target, as the run saw it on its validation worlds
        "validation_0.9_reached": next(({"step": r["step"], "wall_s": r["wall_s"]} for r in rows
                                        if r["success_rate"] >= 0.9), None),
        "validation": ckpt.get("validation"),
    }
    if cfg.init is not None:
        # a run started from another run's checkpoint (pretrain --init): how that one was made too, and
        # the pretraining wall time of both together
        init = Path(cfg.init)
        first = torch.load(init, weights_only=False)
        if "config" in first:
            record["init"] = {"checkpoint": cfg.init, "step": first["step"], "wall_s": first.get("wall_s"),
                              "command": command_of(PretrainConfig.from_saved(first["config"]), "<its run folder>")}
        elif (init.parent / "meta.json").exists():  # a shipped sac.pt: its meta.json has its record
            meta = json.loads((init.parent / "meta.json").read_text())
            record["init"] = {"checkpoint": cfg.init, **_training_record(meta),
                              "ship_command": meta.get("ship_command")}
        else:
            raise ValueError(f"{checkpoint}: its run started from {cfg.init}, which has no training record "
                             "(no config, no meta.json beside it); ship the run it came from instead")
        before = record["init"].get("wall_s_with_init", record["init"]["wall_s"])
        record["wall_s_with_init"] = wall + (before or 0.0)
    return record


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.learner.export", description="checkpoint -> ONNX")
    p.add_argument("--checkpoint", type=Path)
    p.add_argument("--out", type=Path, help="the .onnx file")
    p.add_argument("--name", default="ours")
    p.add_argument("--restamp", type=Path, metavar="ONNX",
                   help="rewrite this exported policy's contract (metadata, doc string) in place, weights untouched")
    args = p.parse_args(argv)
    if args.restamp is not None:
        print(json.dumps({"restamped": str(restamp(args.restamp))}))
        return 0
    if args.checkpoint is None or args.out is None:
        p.error("give --checkpoint and --out (or --restamp ONNX)")
    actor, spec, cfg = actor_of(torch.load(args.checkpoint, weights_only=False))
    print(json.dumps({"onnx": str(export_onnx(actor, spec, args.out, args.name, reverse_to_turn=cfg.reverse_to_turn))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
