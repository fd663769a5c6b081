"""Tiny ONNX models built in the tests (the learner defines the real ones)."""

from __future__ import annotations

import onnx
from onnx import TensorProto, helper


def tiny_policy(path, n_obs=3):
    """action = tanh(W obs): a model with the app's input and output names."""
    w = helper.make_tensor("W", TensorProto.FLOAT, [n_obs, 2], [0.0, 0.0, 0.2, 0.2, 0.5, 0.5][: n_obs * 2])
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["observation", "W"], ["mm"]), helper.make_node("Tanh", ["mm"], ["action"])],
        "policy", [helper.make_tensor_value_info("observation", TensorProto.FLOAT, [1, n_obs])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, 2])], initializer=[w])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path
