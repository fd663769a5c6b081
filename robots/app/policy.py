"""Running an ONNX policy (and a perception backbone) on the device with onnxruntime.

A thin wrapper on purpose: the learner defines the model's inputs and outputs. `PolicyRunner`
takes a path and named inputs and returns named outputs; `PolicyDriver` is the app's use of it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort


class PolicyRunner:
    def __init__(self, path: Path | str, threads: int = 1):
        opts = ort.SessionOptions()
        # A phone or a small board: one thread per model leaves the cores to the camera and the link.
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for missing or bad files
            raise ValueError(f"cannot load the ONNX model {path}: {e}") from e
        self.path = Path(path)
        self.inputs = {i.name: i for i in self.session.get_inputs()}
        self.output_names = [o.name for o in self.session.get_outputs()]

    def run(self, **inputs: Any) -> dict[str, np.ndarray]:
        missing = sorted(set(self.inputs) - set(inputs))
        extra = sorted(set(inputs) - set(self.inputs))
        if missing or extra:
            raise ValueError(f"{self.path.name} takes inputs {sorted(self.inputs)}; "
                             f"missing {missing}, unknown {extra}")
        feed = {k: np.asarray(v, dtype=np.float32) for k, v in inputs.items()}
        return dict(zip(self.output_names, self.session.run(self.output_names, feed), strict=True))


@dataclass
class PolicyDriver:
    """Policy mode. The observation is the goal in the robot frame (distance, sin and cos of its
    heading), then the backbone's features of the camera image when there is a backbone. Input
    `observation` [1, n], output `action` [1, 2]: the wheel commands in [-1, 1].

    The names are this app's convention until the learner issue fixes its export; a model with
    other names fails at load with the names it has."""

    policy: PolicyRunner
    version: str
    backbone: PolicyRunner | None = None

    def __post_init__(self) -> None:
        if "observation" not in self.policy.inputs or "action" not in self.policy.output_names:
            raise ValueError(f"policy {self.policy.path.name} must take `observation` and give `action`; it takes "
                             f"{sorted(self.policy.inputs)} and gives {self.policy.output_names}")

    def observe(self, goal_distance: float, goal_heading: float, image: np.ndarray | None) -> np.ndarray:
        obs = [goal_distance, np.sin(goal_heading), np.cos(goal_heading)]
        if self.backbone is not None:
            if image is None:
                raise ValueError("this policy has a perception backbone and needs camera frames; start with --camera")
            name = next(iter(self.backbone.inputs))
            features = next(iter(self.backbone.run(**{name: image[None]}).values()))
            obs += [float(f) for f in np.ravel(features)]
        return np.asarray(obs, dtype=np.float32)

    def act(self, observation: np.ndarray) -> tuple[float, float]:
        a = np.ravel(self.policy.run(observation=observation[None])["action"])
        return float(np.clip(a[0], -1, 1)), float(np.clip(a[1], -1, 1))
