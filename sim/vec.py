"""Many ProceduralSim envs in one process, stepped as a batch (Gymnasium VectorEnv).

Lighter than gymnasium's SyncVectorEnv: no per-env wrappers, observations written straight into
preallocated batch arrays. Episodes reset on the step they end ("same-step" autoreset): the
returned observation is the new episode's first, the last one is in infos["final_obs"] (its
tracked pose and tracking in infos["final_pose"]). An autoreset builds a new world (~2.6 ms, as
long as ~30 steps) unless `episodes_per_world` > 1 lets it reuse the compiled one (~0.25 ms).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from sim.env import ProceduralSimEnv, SimConfig


class VecProceduralSim(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, config: SimConfig | None = None, **overrides: Any) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.envs = [ProceduralSimEnv(config, **overrides) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._obs = {
            k: np.zeros((num_envs, *sp.shape), sp.dtype) for k, sp in self.single_observation_space.items()
        }
        self._rew = np.zeros(num_envs)
        self._term = np.zeros(num_envs, dtype=bool)
        self._trunc = np.zeros(num_envs, dtype=bool)

    def _put(self, i: int, obs: dict[str, np.ndarray]) -> None:
        for k, v in obs.items():
            self._obs[k][i] = v

    def _batch(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self._obs.items()}

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Seeds: one int (env i gets seed + i), a list, or None."""
        seeds = (
            [seed + i for i in range(self.num_envs)]
            if isinstance(seed, int)
            else seed or [None] * self.num_envs
        )
        world_seeds = np.zeros(self.num_envs, dtype=np.int64)
        for i, (env, s) in enumerate(zip(self.envs, seeds, strict=True)):
            obs, info = env.reset(seed=s, options=options)
            world_seeds[i] = info["world_seed"] if info["world_seed"] is not None else -1
            self._put(i, obs)
        return self._batch(), {"world_seed": world_seeds}

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions)
        reasons: list[str | None] = [None] * self.num_envs
        final: dict[int, dict[str, np.ndarray]] = {}
        final_pose: dict[int, tuple[tuple[float, float, float], bool]] = {}
        for i, env in enumerate(self.envs):
            obs, r, te, tr, info = env.step(actions[i])
            self._rew[i], self._term[i], self._trunc[i] = r, te, tr
            if te or tr:
                reasons[i] = info["reason"]
                final[i] = obs
                final_pose[i] = (env.pose_estimate, env.tracking)
                obs, _ = env.reset()
            self._put(i, obs)
        infos: dict[str, Any] = {"reason": np.array(reasons, dtype=object)}
        if final:
            infos["final_obs"] = final
            infos["final_pose"] = final_pose
        return self._batch(), self._rew.copy(), self._term.copy(), self._trunc.copy(), infos

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()
