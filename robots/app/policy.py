"""Running an ONNX policy (and a perception backbone) on the device with onnxruntime.

`PolicyRunner` is a thin wrapper: a path, named inputs, named outputs. `PolicyDriver` is policy
mode with the learner's export contract.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from contracts.policy.observations import History, ObsSpec
from contracts.policy.waypoints import Waypoints, config_for
from sim.camera import CameraIntrinsics
from sim.unicycle import heading_to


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
        self.metadata: dict[str, str] = dict(self.session.get_modelmeta().custom_metadata_map)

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
    """Policy mode, with the learner's model contract (services/learner/export.py): input `obs`
    [N, history * (2 + features)], output `wheels` [N, 2] in [-1, 1]; the model's metadata names
    `obs_kind`, `obs_features`, `history` and `obs_toward`. The observation is built by the learner's own code
    (contracts.policy.observations), so robot and simulator cannot disagree: per step a frame
    [goal distance (clipped), goal angle, features...], the last `history` frames stacked, the first
    frame repeated at the start. On a robot the features are the perception backbone's output for
    the camera image (`<version>.backbone.onnx`, or the registry's live perception version, named by
    `backbone_version`: an image [1, H, W, 3] in [0, 1] in, the features out).
    `features` replaces the backbone where the features are known without one: a simulated robot gives
    the simulator's floor boundary, as the learner's own training does.
    A policy trained toward waypoints (obs_toward), or any boundary policy with `waypoints` True, sees
    its goal features toward waypoints from the robot's own map of that boundary, and a robot stuck off
    its way turns toward it (contracts.policy.waypoints): what `fleet eval` measures (`waypoints` False:
    straight at the goal, whatever it was trained on)."""

    policy: PolicyRunner
    version: str
    backbone: PolicyRunner | None = None
    features: Callable[[], np.ndarray] | None = None
    backbone_version: str = ""  # recorded with each policy step that the backbone's features drove
    waypoints: bool | None = None  # unset: as the policy was trained (ObsSpec.guided)

    def __post_init__(self) -> None:
        name = self.policy.path.name
        if "obs" not in self.policy.inputs or "wheels" not in self.policy.output_names:
            raise ValueError(f"policy {name} must take `obs` and give `wheels` (services/learner/export.py); "
                             f"it takes {sorted(self.policy.inputs)} and gives {self.policy.output_names}")
        meta = self.policy.metadata
        try:
            self.spec = ObsSpec.from_metadata(meta)
        except ValueError as e:
            raise ValueError(f"policy {name} has unreadable observation metadata {meta}: {e}") from e
        width = self.policy.inputs["obs"].shape[-1]
        if isinstance(width, int) and width != self.spec.dim:
            raise ValueError(f"policy {name} takes {width} numbers but its metadata describes {self.spec.dim}")
        if self.spec.features and self.backbone is None and self.features is None:
            raise ValueError(f"policy {name} needs {self.spec.features} {self.spec.kind} features per frame from a "
                             f"perception backbone; put {self.version}.backbone.onnx beside it")
        try:
            self._waypoints = config_for(self.spec, self.waypoints)
        except ValueError as e:
            raise ValueError(f"policy {name}: {e}") from e
        self._history = History(self.spec)
        self._fresh = True
        self._guide: Waypoints | None = None

    @property
    def guided(self) -> bool:
        """Its goal features point at the robot's own waypoints."""
        return self._waypoints is not None

    @property
    def reads_backbone(self) -> bool:
        """Its features come from the backbone on the camera image (not from `features`, nor none at all)."""
        return bool(self.spec.features) and self.features is None and self.backbone is not None

    def reset(self, goal: tuple[float, float]) -> None:
        """A new episode toward `goal` (in the start frame): the next frame fills the whole history."""
        self._fresh = True
        if self._waypoints is not None:
            cam = CameraIntrinsics()  # the camera of the learner's simulator, whose boundary the policy reads
            self._guide = Waypoints((0.0, 0.0), goal, cam.spaced_columns(self.spec.features), cam, self._waypoints)

    def observe(self, pose: tuple[float, float, float], goal: tuple[float, float],
                image: np.ndarray | None) -> np.ndarray:
        """This step's observation at `pose` (x, y, yaw in the start frame) toward `goal`."""
        features = self._features(image)
        toward = self._guide.goal_features(pose, features) if self._guide is not None else heading_to(pose, goal)
        frame = self.spec.frame(np.array([toward], np.float32), features[None])
        obs = self._history.reset(frame) if self._fresh else self._history.push(frame)
        self._fresh = False
        return obs[0]

    def _features(self, image: np.ndarray | None) -> np.ndarray:
        features = np.zeros(0, np.float32)
        if self.spec.features and self.features is not None:
            features = np.ravel(self.features()).astype(np.float32)
            if features.size != self.spec.features:
                raise ValueError(f"the feature source gave {features.size} features, the policy takes "
                                 f"{self.spec.features}")
        elif self.spec.features:
            assert self.backbone is not None
            if image is None:
                raise ValueError("this policy has a perception backbone and needs camera frames; start with --camera")
            name = next(iter(self.backbone.inputs))
            features = np.ravel(next(iter(self.backbone.run(**{name: image[None]}).values())))
            if features.size != self.spec.features:
                raise ValueError(f"the backbone gave {features.size} features, the policy takes {self.spec.features}")
        return features

    def act(self, observation: np.ndarray) -> tuple[float, float]:
        a = np.clip(np.ravel(self.policy.run(obs=observation[None])["wheels"])[:2], -1, 1)
        if self._guide is not None:
            a = self._guide.wheels(a)
        return float(a[0]), float(a[1])
