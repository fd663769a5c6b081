"""The fleet's motors, learned from its recordings, and the wheel scale that evens them out.

Robots of one build share its flaws (contracts.policy.worlds.FIELD_GAPS: a weak left motor; real motors of a
batch differ by several percent), and a policy trained on ideal wheels curves where it means to go
straight. Every accepted recording holds the wheel commands the robot drove (/controls) and the wheel
speeds they gave (/odometry), so the learner measures the motors as a side effect of following the
fleet: per episode, each wheel's rpm is fitted (least squares) as a weighted sum of the commands of
the few steps before it, since the actuation delay and the motor's lag spread a command over more
than one step; the wheel's gain is the sum of the weights, and the episode gives the ratio of the
gains left / right (the rpm per unit of command, which differs between bodies, cancels). The fleet's
ratio is the median over episodes (robust to the episodes that bumped or stalled). The deployed policy
multiplies the stronger wheel's command by it: `wheel_scale`, one Mul at the end of the ONNX graph
(`calibrated`), so that a robot needs nothing more beside the file than before (the scale is inside the
graph; its contract, contracts.policy.model_contract, says so), and any model, the shipped one
included, can be recalibrated without retraining.
"""

from __future__ import annotations

import io

import numpy as np

from bus.recording import messages
from contracts.policy.model_contract import CONTRACT, PolicyContract

MIN_PAIRS = 20  # command/speed pairs of one episode, away from the dead band, for it to say anything
MIN_COMMAND = 0.1  # |command| below this is too close to a motor's dead band to measure its gain
MIN_FIT = 0.9  # R^2 of the fit of both wheels: lower is an episode that stalled, slipped or bumped
TAPS = (1, 2, 3, 4)  # steps (100 ms) from a command to the readings that show it: up to 0.4 s of delay
SCALE = "wheel_scale"  # the ONNX initializer and metadata key: "left,right"


def ratio_of(controls: np.ndarray, rpm: np.ndarray) -> float | None:
    """Left gain / right gain of one episode, from its steps in time order: controls [T, 2] the
    commands driven at each step (NaN where it drove none), rpm [T, 2] the wheel readings taken at
    each step (before its command). Each wheel's reading is fitted as a sum of the commands of the
    TAPS steps before it (the delay and the motor's lag spread a command over more than one step),
    and its gain is the sum of those weights, the speed a steady command gives. None when the
    episode drove too little, or too unlike a motor (stalled against a wall, lifted), to measure."""
    n = len(controls) - len(TAPS) + 1 - TAPS[0]
    if n < MIN_PAIRS:
        return None
    gains = []
    for w in range(2):
        # row t: the commands of steps t + TAPS[-1] - lag (lag in TAPS) -> reading at t + TAPS[-1]
        u = np.stack([controls[TAPS[-1] - lag:TAPS[-1] - lag + n, w] for lag in TAPS], axis=1)
        y = rpm[TAPS[-1]:TAPS[-1] + n, w]
        keep = (np.abs(u) >= MIN_COMMAND).all(axis=1)  # NaN compares False: steps that drove nothing
        if keep.sum() < MIN_PAIRS:
            return None
        u, y = u[keep], y[keep]
        taps, *_ = np.linalg.lstsq(u, y, rcond=None)
        fit = 1.0 - float(((y - u @ taps) ** 2).sum()) / max(float((y * y).sum()), 1e-12)
        if fit < MIN_FIT:
            return None
        gains.append(float(taps.sum()))
    return gains[0] / gains[1] if min(gains) > 0 else None


def recording_ratio(data: bytes) -> float | None:
    """`ratio_of` a recording: its /odometry readings in time order, each with the /controls of its step."""
    control_at: dict[int, tuple[float, float]] = {}
    rpm_at: dict[int, tuple[float, float]] = {}
    for topic, t, m in messages(data, ["/controls", "/odometry"]):
        if topic == "/controls":
            control_at[t] = (m["left"], m["right"])
        else:
            rpm_at[t] = (m["left_rpm"], m["right_rpm"])
    times = sorted(rpm_at)
    if not times:
        return None
    nan = (float("nan"), float("nan"))
    controls = np.asarray([control_at.get(t, nan) for t in times], np.float64)
    return ratio_of(controls, np.asarray([rpm_at[t] for t in times], np.float64))


def wheel_scale(ratio: float) -> tuple[float, float]:
    """The command scale that evens the wheels out: the stronger one slowed to the weaker one's speed
    (never a gain above 1: a command at full speed would only be clipped)."""
    if not 0 < ratio < float("inf"):
        raise ValueError(f"wheel gain ratio {ratio} must be a positive number")
    return (1.0, ratio) if ratio < 1 else (1.0 / ratio, 1.0)


def scale_of(model: bytes) -> tuple[float, float]:
    """The wheel scale a policy model applies ((1, 1) for one never calibrated)."""
    import onnx

    meta = {p.key: p.value for p in onnx.load_model_from_string(model).metadata_props}
    left, right = (float(x) for x in meta.get(SCALE, "1,1").split(","))
    return left, right


def calibrated(model: bytes, scale: tuple[float, float]) -> bytes:
    """The policy model with its `wheels` output multiplied by `scale` (left, right): a Mul appended to
    the graph, or, on a model calibrated before, its scale replaced (the motors' gains are measured
    from what was driven, so a new scale replaces the old one; it never compounds)."""
    import onnx
    from onnx import helper, numpy_helper

    m = onnx.load_model_from_string(model)
    g = m.graph
    value = numpy_helper.from_array(np.asarray([scale], np.float32), SCALE)
    old = next((i for i, init in enumerate(g.initializer) if init.name == SCALE), None)
    if old is not None:
        g.initializer[old].CopyFrom(value)
    else:
        if [o.name for o in g.output] != ["wheels"]:
            raise ValueError(f"a control policy's only output is 'wheels', not {[o.name for o in g.output]}")
        for node in g.node:  # the node that made `wheels` now makes its uncalibrated form
            node.output[:] = ["wheels_uncalibrated" if o == "wheels" else o for o in node.output]
        g.initializer.append(value)
        g.node.append(helper.make_node("Mul", ["wheels_uncalibrated", SCALE], ["wheels"], name="calibration"))
    meta = {p.key: p.value for p in m.metadata_props if p.key != SCALE}
    if CONTRACT in meta:
        # the contract's words about the output (`outputs`, `inside`, the doc string) name the scale too
        contract = PolicyContract.read(meta).with_scale(scale)
        meta = {**meta, **{k: v for k, v in contract.metadata().items() if k != SCALE}}
        m.doc_string = contract.doc()
    del m.metadata_props[:]
    for k, v in meta.items():
        m.metadata_props.add(key=k, value=v)
    m.metadata_props.add(key=SCALE, value=f"{scale[0]:.6g},{scale[1]:.6g}")
    onnx.checker.check_model(m)
    buf = io.BytesIO()
    onnx.save_model(m, buf)
    return buf.getvalue()
