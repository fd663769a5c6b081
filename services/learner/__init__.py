"""The learner: SAC residual navigation policy over the unicycle model (see docs/learner.md)."""

from pathlib import Path

PRETRAINED = Path(__file__).parent / "pretrained"  # the shipped policies, their networks and figures
SHIPPED = {"ours": PRETRAINED / "policy.onnx", "depthrays": PRETRAINED / "depthrays" / "policy.onnx"}
