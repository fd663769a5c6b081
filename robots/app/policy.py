"""Running an ONNX policy (and a perception backbone) on the device with onnxruntime.

`PolicyRunner` is a thin wrapper: a path, named inputs, named outputs. `PolicyDriver` is policy
mode with the models' own contracts (contracts.policy.model_contract, read from each file's metadata):
it builds what a policy's contract `requires` beside it (the tracked pose toward the goal, the
history, the features, the waypoint guide with the file's own config) and refuses, with the reason,
a model whose contract it cannot meet (a requirement it cannot build, a backbone whose input is not
the RGB [0, 1] NHWC frame this robot gives, columns that are not the policy's) rather than drive it
wrong; a policy trained toward waypoints told to drive without them is warned about.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from contracts.policy.model_contract import BackboneContract, PolicyContract, TensorContract
from contracts.policy.observations import History, ObsSpec
from contracts.policy.waypoints import Waypoints, config_for
from sim.unicycle import heading_to

log = logging.getLogger(__name__)

#: What this code builds beside a model (contracts.policy.model_contract.REQUIREMENTS): a model that
#: requires anything else is refused.
CAN_RUN = frozenset({"tracked_pose", "history", "waypoint_guide", "boundary_backbone", "depth_rays", "camera_rgb"})
#: What the robot feeds a backbone: the camera frame decoded to RGB and divided by 255
#: (robots/app/runner.py), one frame at a time.
FEEDS = TensorContract(("N", "H", "W", 3), "float32", layout="NHWC", channels="RGB", range=(0.0, 1.0))
_WARNED: set[tuple[str, str]] = set()  # (file, version) of the policies told to drive against their contract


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
        try:
            self.contract = PolicyContract.read(meta)
        except ValueError as e:
            raise ValueError(f"policy {name}: cannot meet its contract: {e}") from e
        missing = sorted(set(self.contract.requires) - CAN_RUN)
        if missing:
            raise ValueError(f"policy {name} requires {missing} beside it, which this robot cannot run")
        width = self.policy.inputs["obs"].shape[-1]
        if isinstance(width, int) and width != self.spec.dim:
            raise ValueError(f"policy {name} takes {width} numbers but its metadata describes {self.spec.dim}")
        if self.spec.features and self.backbone is None and self.features is None:
            if self.spec.kind != "boundary":
                raise ValueError(f"policy {name} needs {self.spec.features} {self.spec.kind} per frame, which no "
                                 "perception backbone gives: give it a feature source")
            raise ValueError(f"policy {name} needs {self.spec.features} {self.spec.kind} features per frame from a "
                             f"perception backbone; put {self.version}.backbone.onnx beside it")
        try:
            self._waypoints = config_for(self.spec, self.waypoints)
        except ValueError as e:
            raise ValueError(f"policy {name}: {e}") from e
        if self._waypoints is not None and self.contract.waypoints is not None:
            self._waypoints = self.contract.waypoints  # the guide it was trained with, as its file says
        if self.spec.toward == "waypoints" and self._waypoints is None and (name, self.version) not in _WARNED:
            _WARNED.add((name, self.version))  # once per model: a sim robot makes a driver per episode
            log.warning("policy %s was trained toward the waypoint guide (obs_toward=waypoints) and is told to drive "
                        "without it, straight at the goal: it drives far worse so (docs/learner.md: 0.52 success "
                        "on the eval worlds, 0.97 with the guide)", name)
        self._image_hw: tuple[int, int] | None = None
        self._image_range: tuple[float, float] | None = None
        self._boundary_output = ""
        if self.reads_backbone:
            self._meet_backbone()
        self._history = History(self.spec)
        self._fresh = True
        self._guide: Waypoints | None = None

    def _meet_backbone(self) -> None:
        """Refuse a backbone whose contract this robot cannot meet: an input other than the frame it gives
        (RGB float32 in [0, 1], NHWC, `FEEDS`), a boundary of other columns than the policy reads."""
        assert self.backbone is not None
        name = self.backbone.path.name
        if self.spec.kind != "boundary":
            raise ValueError(f"policy {self.policy.path.name} reads {self.spec.kind}, not a backbone's floor boundary "
                             f"({name}); give it a {self.spec.kind} source")
        try:
            bc = BackboneContract.read(self.backbone.metadata)
        except ValueError as e:
            raise ValueError(f"backbone {name}: cannot meet its contract: {e}") from e
        missing = sorted(set(bc.requires) - CAN_RUN)
        if missing:
            raise ValueError(f"backbone {name} requires {missing} beside it, which this robot cannot run")
        if "boundary" in self.backbone.output_names:
            self._boundary_output = "boundary"
        if bc.image is None:
            # a file from before the contract (or a hand-made test graph): it says nothing of its input,
            # and is fed what the project's backbones take
            log.debug("backbone %s has no contract: fed %s", name, FEEDS.describe("image"))
        else:
            img = bc.image
            wants = {"dtype": img.dtype, "layout": img.layout.split(",")[0].strip(), "channels": img.channels,
                     "range": img.range}
            gives = {"dtype": FEEDS.dtype, "layout": FEEDS.layout, "channels": FEEDS.channels, "range": FEEDS.range}
            differ = {k: v for k, v in wants.items() if v != gives[k]}
            if differ:
                raise ValueError(f"backbone {name} takes {img.describe('image')}; this robot gives "
                                 f"{FEEDS.describe('image')} (differs in {sorted(differ)}): it would see the "
                                 "wrong image and give a wrong boundary")
            h, w = img.shape[1], img.shape[2]
            if isinstance(h, int) and isinstance(w, int):
                self._image_hw = (h, w)
            self._image_range = img.range
        if bc.columns:
            if len(bc.columns) != self.spec.features:
                raise ValueError(f"backbone {name} gives {len(bc.columns)} boundary columns, policy "
                                 f"{self.policy.path.name} takes {self.spec.features}")
            if self.contract.columns and bc.columns != self.contract.columns:
                raise ValueError(f"backbone {name}'s boundary columns {bc.columns} are not the ones policy "
                                 f"{self.policy.path.name} reads {self.contract.columns}")

    @property
    def guided(self) -> bool:
        """Its goal features point at the robot's own waypoints."""
        return self._waypoints is not None

    @property
    def reads_backbone(self) -> bool:
        """Its features come from the backbone on the camera image (not from `features`, nor none at all)."""
        return bool(self.spec.features) and self.features is None and self.backbone is not None

    def reset(self, goal: tuple[float, float], start: tuple[float, float] = (0.0, 0.0)) -> None:
        """A new episode toward `goal`: the next frame fills the whole history. Poses and goal are in the
        frame the episode started in (a robot's), or in any other with the start's position `start`
        (the guide's map is centred on it)."""
        self._fresh = True
        if self._waypoints is not None:
            # the camera and columns of the boundary the policy reads, as its contract says
            c = self.contract
            self._guide = Waypoints(start, goal, np.asarray(c.columns, np.intp), c.camera, self._waypoints)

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
            self._check_image(image)
            name = next(iter(self.backbone.inputs))
            out = self.backbone.run(**{name: image[None]})
            features = np.ravel(out[self._boundary_output] if self._boundary_output else next(iter(out.values())))
            if features.size != self.spec.features:
                raise ValueError(f"the backbone gave {features.size} features, the policy takes {self.spec.features}")
        return features

    def _check_image(self, image: np.ndarray) -> None:
        """The frame is what the backbone's contract takes: its size, and its range (a frame of 0..255 runs
        without an error and gives a boundary 15-18 px off: refused here instead)."""
        if self._image_hw is not None and tuple(image.shape[:2]) != self._image_hw:
            raise ValueError(f"the camera frame is {image.shape[0]} x {image.shape[1]}; the backbone takes "
                             f"{self._image_hw[0]} x {self._image_hw[1]}: resize it first")
        if self._image_range is not None:
            lo, hi = float(image.min()), float(image.max())
            if lo < self._image_range[0] or hi > self._image_range[1]:
                raise ValueError(f"the camera frame is in [{lo:g}, {hi:g}]; the backbone takes "
                                 f"[{self._image_range[0]:g}, {self._image_range[1]:g}] (uint8 / 255)")

    def act(self, observation: np.ndarray) -> tuple[float, float]:
        a = np.clip(np.ravel(self.policy.run(obs=observation[None])["wheels"])[:2], -1, 1)
        if self._guide is not None:
            a = self._guide.wheels(a)
        return float(a[0]), float(a[1])
