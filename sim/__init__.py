"""ProceduralSim on MuJoCo: procedural rooms, the OpenBot model, its sensors, a Gymnasium env.

Importing `sim` registers "ProceduralSim-v0" (where gymnasium is installed):

    import gymnasium, sim
    env = gymnasium.make("ProceduralSim-v0", action_mode="residual")

The package itself stays light: the robot side (`robots/real`, `robots/app`, `contracts/policy`) imports
`sim.camera`, `sim.unicycle`, `sim.envspec` and `sim.robot.openbot` on a robot computer that has neither
MuJoCo nor gymnasium (`pip install openbot-fleet` without `[site]`, docs/robots.md), and importing any
`sim.*` module runs this file first. So nothing here imports MuJoCo: the registration names its entry
point as a string (gymnasium imports `sim.env` only at `make`), and the re-exports below are resolved
on first use.
"""

import importlib
import os
from typing import Any

# Headless rendering unless the user chose otherwise; must happen before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")

try:
    import gymnasium
except ImportError:  # a robot computer's install: no env to register, and nothing here needs one
    gymnasium = None

ENV_ID = "ProceduralSim-v0"

if gymnasium is not None and ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="sim.env:ProceduralSimEnv")

# name -> the module that defines it; `Physics` needs MuJoCo, `EnvSpec` and its kin numba and OpenCV.
_EXPORTS = {
    "CameraIntrinsics": "sim.camera",
    "EnvSpec": "sim.envspec",
    "Ranges": "sim.envspec",
    "generate": "sim.envspec",
    "split_seeds": "sim.envspec",
    "Gaps": "sim.gaps",
    "Physics": "sim.world",
}


def __getattr__(name: str) -> Any:
    """`sim.Physics` and the other re-exports, imported when first asked for (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next lookup is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


__all__ = ["ENV_ID", "CameraIntrinsics", "EnvSpec", "Gaps", "Physics", "Ranges", "generate", "split_seeds"]
