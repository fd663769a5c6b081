"""ProceduralSim on MuJoCo: procedural rooms, the OpenBot model, its sensors, a Gymnasium env.

Importing `sim` registers "ProceduralSim-v0":

    import gymnasium, sim
    env = gymnasium.make("ProceduralSim-v0", action_mode="residual")
"""

import os

# Headless rendering unless the user chose otherwise; must happen before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium

from sim.camera import CameraIntrinsics
from sim.envspec import EnvSpec, Ranges, generate, split_seeds
from sim.gaps import Gaps
from sim.world import Physics

ENV_ID = "ProceduralSim-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="sim.env:ProceduralSimEnv")

__all__ = ["ENV_ID", "CameraIntrinsics", "EnvSpec", "Gaps", "Physics", "Ranges", "generate", "split_seeds"]
