"""The backbone's ONNX contract for robots (what `<version>.backbone.onnx` computes):

  input   image     [N, 90, 160, 3] float32, RGB in [0, 1] (the camera's uint8 frame / 255), rows top
                    to bottom, as the phone camera and sim.render give it
  output  boundary  [N, 32] float32, the policy's features: uppermost floor row / 90 of 32 evenly
                    spaced columns (round(linspace(0, 159, 32)), SimConfig.boundary_columns); 1 = no
                    floor in that column. The first output, which robots/app/policy.py feeds the policy.
  output  floor     [N, 90, 160] float32, floor probability per pixel (for the app's overlay, labels)

The U-Net's down-scaling to 32 x 64 and its up-scaling back are inside the graph, and so is the
boundary extraction, so a robot needs nothing but the file. metadata_props: backbone, version,
input_hw (32x64), image_hw (90x160), columns.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from bus import onnx_export
from services.perception.dataset import HEIGHT, WIDTH
from services.perception.unet import INPUT_HW, UNet

COLUMNS = 32
#: The policy's columns, as sim.env.ProceduralSimEnv computes them.
COLUMN_INDEX = np.round(np.linspace(0, WIDTH - 1, COLUMNS)).astype(np.int64)
SPEC = {
    "inputs": {"image": {"shape": ["N", HEIGHT, WIDTH, 3], "dtype": "float32", "doc": "RGB in [0, 1]"}},
    "outputs": {
        "boundary": {"shape": ["N", COLUMNS], "dtype": "float32", "doc": "uppermost floor row / 90, 32 columns"},
        "floor": {"shape": ["N", HEIGHT, WIDTH], "dtype": "float32", "doc": "floor probability"},
    },
}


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


def export_onnx(unet: UNet, out: Path, version: str = "", name: str = "unet") -> Path:
    meta = {"backbone": name, "version": version, "input_hw": f"{INPUT_HW[0]}x{INPUT_HW[1]}",
            "image_hw": f"{HEIGHT}x{WIDTH}", "columns": ",".join(str(int(c)) for c in COLUMN_INDEX)}
    return onnx_export.export(DeployedBackbone(unet.eval()), torch.zeros(1, HEIGHT, WIDTH, 3), out, ["image"],
                              ["boundary", "floor"], meta, __doc__.split("\n\n")[0])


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
