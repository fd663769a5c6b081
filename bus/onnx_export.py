"""Export of a torch module to the ONNX file a robot runs: batch-sized inputs and outputs, and what the
robot needs to know of it in the file's metadata (the control policies' and the backbones' exports)."""

from __future__ import annotations

import warnings
from pathlib import Path

import torch

OPSET = 17


def export(model: torch.nn.Module, example: torch.Tensor, out: Path, inputs: list[str], outputs: list[str],
           metadata: dict[str, str], doc: str) -> Path:
    """Write `model` (traced on `example`, dimension 0 of every input and output the batch) to `out`."""
    import onnx

    out.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # the TorchScript exporter's deprecation notice: it is the one that folds BN
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(model.eval(), (example,), str(out), input_names=inputs, output_names=outputs,
                          dynamic_axes={name: {0: "N"} for name in inputs + outputs}, opset_version=OPSET,
                          dynamo=False)
    m = onnx.load(str(out))
    for k, v in metadata.items():
        m.metadata_props.add(key=k, value=v)
    m.doc_string = doc
    onnx.save(m, str(out))
    return out
