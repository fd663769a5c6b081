"""Tiny ONNX models with the learner's export contract (services/learner/export.py), built in the tests."""

from __future__ import annotations

import onnx
from onnx import TensorProto, helper


def save(graph: onnx.GraphProto, path, **meta: str):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def tiny_policy(path, history: int = 5, kind: str = "boundary"):
    """wheels = tanh(0.1 * newest goal distance) on both sides: straight ahead, slower near the goal."""
    dim = history * 2
    w = [0.0] * (dim * 2)
    w[(dim - 2) * 2] = w[(dim - 2) * 2 + 1] = 0.1  # the newest frame's distance row
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "W"], ["mm"]), helper.make_node("Tanh", ["mm"], ["wheels"])],
        "policy", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", dim])],
        [helper.make_tensor_value_info("wheels", TensorProto.FLOAT, ["N", 2])],
        initializer=[helper.make_tensor("W", TensorProto.FLOAT, [dim, 2], w)])
    return save(graph, path, obs_kind=kind, obs_features="0", history=str(history))


def tiny_backbone_and_policy(folder):
    """A backbone giving one feature (the image's mean) and a policy (history 1) steering by it."""
    graph = helper.make_graph(
        [helper.make_node("ReduceMean", ["image"], ["features"], axes=[1, 2, 3], keepdims=0),
         helper.make_node("Unsqueeze", ["features", "one"], ["out"])],
        "backbone", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, None, None, 3])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 1])],
        initializer=[helper.make_tensor("one", TensorProto.INT64, [1], [1])])
    backbone = save(graph, folder / "v1.backbone.onnx")
    pg = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "W"], ["wheels"])], "p",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", 3])],
        [helper.make_tensor_value_info("wheels", TensorProto.FLOAT, ["N", 2])],
        initializer=[helper.make_tensor("W", TensorProto.FLOAT, [3, 2], [0, 0, 0, 0, 1, -1])])
    policy = save(pg, folder / "v1.onnx", obs_kind="boundary", obs_features="1", history="1")
    return policy, backbone


def flat_backbone(path, features: int):
    """A stand-in backbone: every feature is the image's mean brightness ([1, features])."""
    graph = helper.make_graph(
        [helper.make_node("ReduceMean", ["image"], ["m"], axes=[1, 2, 3], keepdims=0),
         helper.make_node("Unsqueeze", ["m", "one"], ["m2"]),
         helper.make_node("Tile", ["m2", "reps"], ["features"])],
        "backbone", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, None, None, 3])],
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, [1, features])],
        initializer=[helper.make_tensor("one", TensorProto.INT64, [1], [1]),
                     helper.make_tensor("reps", TensorProto.INT64, [2], [1, features])])
    return save(graph, path)
