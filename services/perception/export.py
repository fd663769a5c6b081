"""The backbone's ONNX contract for robots (what `<version>.backbone.onnx` computes):

  input   image     [N, 90, 160, 3] float32, NHWC, RGB in [0, 1] (the camera's uint8 frame / 255), rows top
                    to bottom, as the phone camera and sim.render give it. Not 0..255, not BGR (OpenCV's
                    decode order): either gives a wrong boundary without an error (0..255: ~15-18 px off)
  output  boundary  [N, 32] float32 in [0, 1], the policy's features: uppermost floor row / 90 of 32 evenly
                    spaced columns (round(linspace(0, 159, 32)), SimConfig.boundary_columns); 1 = no
                    floor in that column. The first output, which robots/app/policy.py feeds the policy.
  output  floor     [N, 90, 160] float32 in [0, 1], floor probability per pixel (for the app's overlay, labels)

The U-Net's down-scaling to 32 x 64 and its up-scaling back are inside the graph, and so is the
boundary extraction; beside it a robot runs only the camera's conversion to that input. The file
carries this contract itself (contracts.policy.model_contract.BackboneContract: metadata_props backbone,
version, contract, inputs, outputs, requires, inside, image_hw, input_hw, columns; and the doc
string), which robots/app/policy.py reads and refuses a backbone it cannot feed.

    python -m services.perception.export --restamp services/perception/pretrained/backbone.onnx --version V
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from bus import onnx_export
from contracts.policy.model_contract import BackboneContract
from services.perception.dataset import HEIGHT, WIDTH
from services.perception.unet import INPUT_HW, UNet

COLUMNS = 32
#: The policy's columns, as sim.env.ProceduralSimEnv computes them.
COLUMN_INDEX = np.round(np.linspace(0, WIDTH - 1, COLUMNS)).astype(np.int64)


class DeployedBackbone(nn.Module):
    """image NHWC [0, 1] -> (boundary [N, 32], floor probability [N, 90, 160])."""

    def __init__(self, unet: UNet):
        super().__init__()
        self.unet = unet
        self.register_buffer("columns", torch.from_numpy(COLUMN_INDEX))
        self.register_buffer("rows", torch.arange(HEIGHT, dtype=torch.float32).view(1, HEIGHT, 1))

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor]:
        prob = torch.sigmoid(self.unet(image.permute(0, 3, 1, 2))).squeeze(1)
        floor = (prob[:, :, self.columns] > 0.5).float()
        # The uppermost floor row: the smallest row index among floor pixels (HEIGHT where none);
        # a min over rows, not argmax, exports to plain ONNX ops with the same semantics.
        row = torch.where(floor > 0, self.rows, torch.full_like(floor, float(HEIGHT))).amin(dim=1)
        return row / HEIGHT, prob


def contract_of(name: str, version: str) -> BackboneContract:
    """The contract of this module's backbones."""
    return BackboneContract(name, version, (HEIGHT, WIDTH), tuple(int(c) for c in COLUMN_INDEX), INPUT_HW)


#: The inputs and outputs a published perception version declares to the registry: the contract's.
SPEC = {part: {k: t.to_json() for k, t in tensors.items()}
        for part, tensors in zip(("inputs", "outputs"), contract_of("unet", "").tensors(), strict=True)}


def export_onnx(unet: UNet, out: Path, version: str = "", name: str = "unet") -> Path:
    """The deployed backbone at `out`, its contract in its metadata and doc string (`version` "": named by
    its weights, so that every file has one)."""
    deployed = DeployedBackbone(unet.eval())
    contract = contract_of(name, version or f"{name}-{onnx_export.weights_id(deployed)}")
    return onnx_export.export(deployed, torch.zeros(1, HEIGHT, WIDTH, 3), out, ["image"], ["boundary", "floor"],
                              contract.metadata(), contract.doc())


def restamp(path: Path, version: str = "") -> Path:
    """A backbone file already exported, its metadata and doc string rewritten with its whole contract
    (its name kept, its version `version` or the one it had), the graph untouched."""
    meta = onnx_export.metadata_of(path)
    version = version or meta.get("version", "")
    if not version:
        raise ValueError(f"{path} has no version: give one")
    contract = contract_of(meta.get("backbone", "unet"), version)
    return onnx_export.restamp(path, contract.metadata(), contract.doc())


class OnnxBackbone:
    """Runs an exported backbone with onnxruntime on one thread, as a robot does."""

    def __init__(self, path: Path | str | bytes, threads: int = 1):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        src = path if isinstance(path, bytes) else str(path)
        self.session = ort.InferenceSession(src, opts, providers=["CPUExecutionProvider"])

    def __call__(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """uint8 frames (N, 90, 160, 3) -> (boundary [N, 32], floor probability [N, 90, 160])."""
        image = np.asarray(rgb, np.float32) / np.float32(255)
        boundary, floor = self.session.run(["boundary", "floor"], {"image": image})
        return boundary, floor


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.perception.export",
                                description="rewrite an exported backbone's contract (metadata, doc string) in place")
    p.add_argument("--restamp", type=Path, required=True, metavar="ONNX")
    p.add_argument("--version", default="", help="its version (default: the one it has)")
    args = p.parse_args(argv)
    print(json.dumps({"restamped": str(restamp(args.restamp, args.version))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
