"""Export of a torch module to the ONNX file a robot runs: batch-sized inputs and outputs, and what the
robot needs to know of it in the file's metadata and doc string (the control policies' and the
backbones' exports; their words are contracts.policy.model_contract's). `restamp` rewrites those of a
file already shipped, its graph and weights untouched."""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    import onnx

OPSET = 17


def weights_id(model: torch.nn.Module) -> str:
    """12 hex digits of the sha256 of the module's parameters and buffers: the version of an export that
    was given none (an online candidate, a retrained backbone), the same for the same weights."""
    h = hashlib.sha256()
    for name, t in model.state_dict().items():
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:12]


def export(model: torch.nn.Module, example: torch.Tensor, out: Path, inputs: list[str], outputs: list[str],
           metadata: dict[str, str], doc: str) -> Path:
    """Write `model` (traced on `example`, dimension 0 of every input and output the batch) to `out`."""
    import onnx  # lazy: the site's package; bus is in the robot's install, which has neither it nor torch

    out.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():  # the TorchScript exporter's deprecation notice: it is the one that folds BN
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(model.eval(), (example,), str(out), input_names=inputs, output_names=outputs,
                          dynamic_axes={name: {0: "N"} for name in inputs + outputs}, opset_version=OPSET,
                          dynamo=False)
    m = onnx.load(str(out))
    stamp(m, metadata, doc)
    onnx.save(m, str(out))
    return out


def stamp(m: onnx.ModelProto, metadata: dict[str, str], doc: str) -> None:
    """Set the model's metadata_props to `metadata` (all of them: keys not in it go) and its doc string."""
    del m.metadata_props[:]
    for k, v in metadata.items():
        m.metadata_props.add(key=k, value=v)
    m.doc_string = doc


def graph_digest(m: onnx.ModelProto) -> str:
    """sha256 of the graph alone (nodes, initializers, inputs and outputs), without metadata and doc."""
    return hashlib.sha256(m.graph.SerializeToString(deterministic=True)).hexdigest()


def restamp(path: Path, metadata: dict[str, str], doc: str) -> Path:
    """Rewrite a shipped file's metadata and doc string in place, without exporting again: the graph, its
    weights above all, stays byte for byte what it was (checked)."""
    import onnx  # lazy: the site's package; bus is in the robot's install, which has neither it nor torch

    m = onnx.load(str(path))
    before = graph_digest(m), [i.SerializeToString() for i in m.graph.initializer]
    stamp(m, metadata, doc)
    onnx.checker.check_model(m)
    if (graph_digest(m), [i.SerializeToString() for i in m.graph.initializer]) != before:
        raise AssertionError(f"{path}: restamping changed the graph")
    onnx.save(m, str(path))
    again = onnx.load(str(path))
    if (graph_digest(again), [i.SerializeToString() for i in again.graph.initializer]) != before:
        raise AssertionError(f"{path}: the saved graph differs from the one loaded")
    return path


def metadata_of(path: Path) -> dict[str, str]:
    """A file's metadata_props."""
    import onnx  # lazy: the site's package; bus is in the robot's install, which has neither it nor torch

    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}
