"""What a shipped ONNX model needs from the robot that runs it: its contract, written into the file's
metadata (onnx metadata_props) and doc string by the exporters, and read back on the robot.

A model's file alone does not drive a robot: the control policy reads an observation that the robot
builds (the tracked pose toward a goal or a waypoint, a history of frames, the backbone's boundary),
and the backbone reads the camera frame in one range, channel order and layout. Both are written
down here once, so that the exporters (services/learner/export.py, services/perception/export.py,
services/learner/calibration.py) stamp every file with the same words the robot reads back
(robots/app/policy.py): a robot that cannot meet a model's contract refuses it with a reason instead
of driving it wrong without a sign.

Keys (all strings; JSON where structured):

  contract   the contract's format: "openbot-fleet/control-policy/1", "openbot-fleet/perception-backbone/1"
  version    the model's own version (never empty in a new export)
  inputs     JSON {name: TensorContract}: shape with the batch "N", dtype, layout, channel order,
             range and units
  outputs    JSON {name: TensorContract}: what each output means
  requires   JSON [id, ...]: what must run beside the model (REQUIREMENTS says what each id means);
             a robot that does not know an id cannot run the model
  inside     JSON [str, ...]: what is inside the graph and must NOT be run again beside it

and per kind: a policy's obs_kind, obs_features, history, angle_index, obs_dim, obs_toward
(contracts.policy.observations), reverse_to_turn, wheel_scale (calibrated versions), waypoints (JSON
WaypointConfig of the guide it was trained with, when obs_toward = waypoints); a backbone's
image_hw, input_hw, columns. Files without `contract` (exported before it) are read as they were.

Only the metadata dict and the doc string: the robot reads them with onnxruntime
(`InferenceSession.get_modelmeta()`), with neither torch nor onnx.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from contracts.policy.observations import HISTORY, MAX_GOAL_DISTANCE, ObsSpec
from contracts.policy.waypoints import WaypointConfig
from sim.camera import CameraIntrinsics

CONTRACT = "contract"
POLICY_FORMAT = "openbot-fleet/control-policy/1"
BACKBONE_FORMAT = "openbot-fleet/perception-backbone/1"

#: What may have to run beside a model, by the id its `requires` names. A robot's code that cannot
#: build one of them refuses the model (robots/app/policy.py `CAN_RUN`).
REQUIREMENTS: dict[str, str] = {
    "tracked_pose": "the goal's distance (m, clipped to 5) and angle (rad, + = left) from the robot's "
                    "tracked pose (the phone's tracking), in the frame the episode started in",
    "history": f"the last `history` frames (HISTORY = {HISTORY}), oldest first, flattened; the first frame "
               "repeated at an episode's start (contracts.policy.observations.History)",
    "waypoint_guide": "contracts.policy.waypoints.Waypoints with the WaypointConfig in metadata `waypoints`, "
                      "one per episode, mapping the boundary features the policy sees: the goal features "
                      "point at its waypoint, not the goal, and its `wheels` (the unstick turn) is applied to "
                      "the model's output",
    "boundary_backbone": "the features: the floor boundary of the camera frame, a perception backbone's "
                         "`boundary` output (contract openbot-fleet/perception-backbone/1) with the same "
                         "columns (metadata `columns`), or the simulator's own",
    "depth_rays": "the features: depth rays parallel to the floor, distance / 5 m, from the robot's depth "
                  "sensor or the simulator",
    "camera_rgb": "the camera frame as RGB float32 in [0, 1] (uint8 / 255), NHWC, at the `image` input's size",
}


@dataclass(frozen=True)
class TensorContract:
    """One input or output: its shape ("N" the batch), dtype, and what its numbers are."""

    shape: tuple[int | str, ...]
    dtype: str = "float32"
    layout: str = ""  # e.g. NHWC for images, or how a flat row is made
    channels: str = ""  # RGB | BGR, for images
    range: tuple[float, float] | None = None  # every element within it
    units: str = ""
    doc: str = ""

    def to_json(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if v not in ("", None)}
        d["shape"] = list(self.shape)
        if self.range is not None:
            d["range"] = list(self.range)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TensorContract:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"a tensor's contract has unknown fields {unknown}")
        r = d.get("range")
        return cls(tuple(d["shape"]), d.get("dtype", "float32"), d.get("layout", ""), d.get("channels", ""),
                   None if r is None else (float(r[0]), float(r[1])), d.get("units", ""), d.get("doc", ""))

    def describe(self, name: str) -> str:
        shape = "[" + ", ".join(str(s) for s in self.shape) + "]"
        parts = [f"{name} {shape} {self.dtype}"]
        parts += [p for p in (self.layout, self.channels) if p]
        if self.range is not None:
            parts.append(f"in [{self.range[0]:g}, {self.range[1]:g}]")
        if self.units:
            parts.append(self.units)
        return ", ".join(parts) + (f": {self.doc}" if self.doc else "")


def _tensors(meta: dict[str, str], key: str) -> dict[str, TensorContract]:
    return {k: TensorContract.from_json(v) for k, v in json.loads(meta[key]).items()}


def _dump(tensors: dict[str, TensorContract]) -> str:
    return json.dumps({k: v.to_json() for k, v in tensors.items()}, separators=(",", ":"))


def _check_format(meta: dict[str, str], fmt: str) -> str:
    """A file's contract is `fmt` (or none: a file from before contracts), and it requires nothing this
    code does not know; raises ValueError saying which. Returns `fmt`."""
    got = meta.get(CONTRACT, "")
    if got not in ("", fmt):
        raise ValueError(f"its contract is {got!r}; this code reads {fmt!r}")
    for r in json.loads(meta.get("requires", "[]")):
        if r not in REQUIREMENTS:
            raise ValueError(f"it requires {r!r} beside it, which this code does not know")
    return fmt


def _doc(title: str, version: str, inputs: dict[str, TensorContract], outputs: dict[str, TensorContract],
         requires: tuple[str, ...], inside: tuple[str, ...], extra: list[str]) -> str:
    lines = [f"{title} ({version}); contract format in metadata `contract`.", ""]
    lines += [f"input   {t.describe(n)}" for n, t in inputs.items()]
    lines += [f"output  {t.describe(n)}" for n, t in outputs.items()]
    lines += ["", "Must run beside it (metadata `requires`):"]
    lines += [f"  {r}: {REQUIREMENTS[r]}" for r in requires] or ["  nothing"]
    lines += ["Inside the graph (metadata `inside`; not to be run again): " + ("; ".join(inside) or "nothing")]
    return "\n".join(lines + extra)


@dataclass(frozen=True)
class PolicyContract:
    """A control policy's contract (services/learner/export.py writes it, robots/app/policy.py reads it)."""

    name: str
    version: str
    spec: ObsSpec
    reverse_to_turn: bool = False
    wheel_scale: tuple[float, float] = (1.0, 1.0)
    waypoints: WaypointConfig | None = None  # the guide's config where spec.toward is waypoints
    columns: tuple[int, ...] = ()  # the image columns of boundary features (of the guide's camera)
    camera: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    format: str = POLICY_FORMAT

    @property
    def requires(self) -> tuple[str, ...]:
        features = {"boundary": ("boundary_backbone",), "rays": ("depth_rays",)}[self.spec.kind]
        guide = ("waypoint_guide",) if self.spec.toward == "waypoints" else ()
        return ("tracked_pose", "history", *features, *guide)

    @property
    def inside(self) -> tuple[str, ...]:
        parts = ["the unicycle base (eq. 1) on the newest frame's goal angle, plus the residual, clipped to [-1, 1]"]
        if self.reverse_to_turn:
            parts.append("reverse_to_turn: a negative forward speed turned into turning toward the goal")
        if self.wheel_scale != (1.0, 1.0):
            parts.append(f"wheel_scale {self.wheel_scale[0]:.6g},{self.wheel_scale[1]:.6g}: the output multiplied "
                         "by it, the fleet's motors evened out")
        return tuple(parts)

    def tensors(self) -> tuple[dict[str, TensorContract], dict[str, TensorContract]]:
        s = self.spec
        feature = ("floor boundary: uppermost floor row / image height of each of the `columns` (1 = no floor)"
                   if s.kind == "boundary" else f"depth rays: distance / {MAX_GOAL_DISTANCE:g} m")
        toward = "the next waypoint of the robot's own map (requires waypoint_guide)" if s.toward == "waypoints" \
            else "the goal itself"
        obs = TensorContract(
            ("N", s.dim), layout=f"{s.history} frames oldest first, a frame = [goal distance, goal angle, "
                                 f"{s.features} features]; the newest goal angle at index {s.angle_index}",
            units="m, rad, features in [0, 1]",
            doc=f"goal distance m in [0, {MAX_GOAL_DISTANCE:g}] and angle rad (+ = left) toward {toward}; {feature}")
        scale = "" if self.wheel_scale == (1.0, 1.0) else f", times wheel_scale {self.wheel_scale}"
        wheels = TensorContract(("N", 2), layout="(left, right)", range=(-1.0, 1.0),
                                units="wheel command, a fraction of full speed (+ = forward)",
                                doc="to the motors as they are" + scale)
        return {"obs": obs}, {"wheels": wheels}

    def metadata(self) -> dict[str, str]:
        inputs, outputs = self.tensors()
        meta = {"policy": self.name, "version": self.version, **self.spec.metadata(),
                "reverse_to_turn": str(self.reverse_to_turn).lower(), CONTRACT: self.format,
                "inputs": _dump(inputs), "outputs": _dump(outputs), "requires": json.dumps(list(self.requires)),
                "inside": json.dumps(list(self.inside)), "camera": json.dumps(asdict(self.camera))}
        if self.columns:
            meta["columns"] = ",".join(str(c) for c in self.columns)
        if self.waypoints is not None:
            meta["waypoints"] = json.dumps(asdict(self.waypoints), separators=(",", ":"))
        if self.wheel_scale != (1.0, 1.0):
            meta["wheel_scale"] = f"{self.wheel_scale[0]:.6g},{self.wheel_scale[1]:.6g}"
        return meta

    def doc(self) -> str:
        inputs, outputs = self.tensors()
        s = self.spec
        extra = ["", f"Observation: obs_kind {s.kind}, {s.features} features, history {s.history}, "
                     f"goal features toward {s.toward} (obs_toward)."]
        if self.waypoints is not None:
            extra.append("It was trained toward waypoints and drives badly straight at the goal: run the guide.")
        return _doc(f"Control policy {self.name}", self.version, inputs, outputs, self.requires, self.inside, extra)

    @classmethod
    def of(cls, spec: ObsSpec, name: str, version: str, reverse_to_turn: bool = False,
           wheel_scale: tuple[float, float] = (1.0, 1.0)) -> PolicyContract:
        """The contract of a new export: the guide's default config where it drives toward waypoints."""
        cam = CameraIntrinsics()
        columns = tuple(int(c) for c in cam.spaced_columns(spec.features)) if spec.kind == "boundary" else ()
        return cls(name, version, spec, reverse_to_turn, wheel_scale,
                   WaypointConfig() if spec.toward == "waypoints" else None, columns, cam)

    @classmethod
    def read(cls, meta: dict[str, str]) -> PolicyContract:
        """A policy's contract from its metadata; raises ValueError where it cannot be read. A file from
        before `contract` gets the defaults it was made with (the guide's default config, the sim's camera)."""
        spec = ObsSpec.from_metadata(meta)
        fmt = _check_format(meta, POLICY_FORMAT)
        scale = tuple(float(x) for x in meta.get("wheel_scale", "1,1").split(","))
        waypoints = None
        if "waypoints" in meta:
            cfg = json.loads(meta["waypoints"])
            unknown = sorted(set(cfg) - {f.name for f in fields(WaypointConfig)})
            if unknown:
                raise ValueError(f"its waypoint guide has settings {unknown} that this code's guide does not have")
            waypoints = WaypointConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
        elif spec.toward == "waypoints":
            waypoints = WaypointConfig()
        camera = CameraIntrinsics(**json.loads(meta["camera"])) if "camera" in meta else CameraIntrinsics()
        columns = tuple(int(c) for c in meta["columns"].split(",")) if meta.get("columns") else (
            tuple(int(c) for c in camera.spaced_columns(spec.features)) if spec.kind == "boundary" else ())
        return cls(meta.get("policy", ""), meta.get("version", ""), spec, meta.get("reverse_to_turn") == "true",
                   (scale[0], scale[1]), waypoints, columns, camera, fmt)

    def with_scale(self, scale: tuple[float, float]) -> PolicyContract:
        return PolicyContract(self.name, self.version, self.spec, self.reverse_to_turn, scale, self.waypoints,
                              self.columns, self.camera, self.format)


@dataclass(frozen=True)
class BackboneContract:
    """A perception backbone's contract (services/perception/export.py writes it, robots/app/policy.py reads it)."""

    name: str
    version: str
    image_hw: tuple[int, int]
    columns: tuple[int, ...]
    input_hw: tuple[int, int] | None = None  # the size the graph shrinks the image to (inside it)
    image: TensorContract | None = None  # None: a file from before `contract`, whose input is not described
    format: str = BACKBONE_FORMAT

    requires: tuple[str, ...] = ("camera_rgb",)

    @property
    def inside(self) -> tuple[str, ...]:
        shrink = f" to {self.input_hw[0]} x {self.input_hw[1]}" if self.input_hw else ""
        return (f"the image's shrinking{shrink} (area), the U-Net, the logits' scaling back to "
                f"{self.image_hw[0]} x {self.image_hw[1]}, the boundary extraction",)

    def tensors(self) -> tuple[dict[str, TensorContract], dict[str, TensorContract]]:
        h, w = self.image_hw
        image = self.image or TensorContract(
            ("N", h, w, 3), layout="NHWC", channels="RGB", range=(0.0, 1.0), units="uint8 / 255",
            doc="the camera frame at this size, rows top to bottom (resize a larger one first); NOT 0..255 and "
                "NOT BGR (OpenCV's decode order): either gives a wrong boundary without an error")
        boundary = TensorContract(("N", len(self.columns)), range=(0.0, 1.0), units=f"row / {h}",
                                  layout="one per column of `columns`, left to right",
                                  doc="the uppermost floor row of each column over the image height; 1 = no "
                                      "floor in that column: the control policy's features (obs_kind boundary)")
        floor = TensorContract(("N", h, w), range=(0.0, 1.0), units="probability",
                               doc="floor probability per pixel (the app's overlay, labels)")
        return {"image": image}, {"boundary": boundary, "floor": floor}

    def metadata(self) -> dict[str, str]:
        inputs, outputs = self.tensors()
        meta = {"backbone": self.name, "version": self.version, CONTRACT: self.format,
                "image_hw": f"{self.image_hw[0]}x{self.image_hw[1]}",
                "columns": ",".join(str(c) for c in self.columns),
                "inputs": _dump(inputs), "outputs": _dump(outputs), "requires": json.dumps(list(self.requires)),
                "inside": json.dumps(list(self.inside))}
        if self.input_hw:
            meta["input_hw"] = f"{self.input_hw[0]}x{self.input_hw[1]}"
        return meta

    def doc(self) -> str:
        inputs, outputs = self.tensors()
        extra = ["", f"columns (of the {self.image_hw[1]}-pixel-wide image): " + ",".join(map(str, self.columns))]
        return _doc(f"Perception backbone {self.name}", self.version, inputs, outputs, self.requires, self.inside,
                    extra)

    @classmethod
    def read(cls, meta: dict[str, str]) -> BackboneContract:
        """A backbone's contract from its metadata; raises ValueError where it cannot be read."""
        fmt = _check_format(meta, BACKBONE_FORMAT)

        def hw(key: str) -> tuple[int, int] | None:
            if not meta.get(key):
                return None
            a, b = meta[key].split("x")
            return int(a), int(b)

        image = _tensors(meta, "inputs").get("image") if "inputs" in meta else None
        columns = tuple(int(c) for c in meta["columns"].split(",")) if meta.get("columns") else ()
        return cls(meta.get("backbone", ""), meta.get("version", ""), hw("image_hw") or (0, 0), columns,
                   hw("input_hw"), image, fmt)

    @property
    def described(self) -> bool:
        """Whether the file says what its input is (files from before the contract do not)."""
        return self.image is not None
