"""ProceduralSimEnv: the Gymnasium env of ProceduralSim ("ProceduralSim-v0").

Each reset builds a new world (from the env's split of seeds, or from `options`; with
`episodes_per_world` > 1 a drawn world serves that many episodes, each with a new start and goal),
each step runs one control step (10 Hz by default) of physics and returns the observations asked
for:

  goal          [distance (m), angle (rad, + = left)] to the goal, from the tracked pose
  boundary      floor boundary row / image height of `boundary_columns` evenly spaced columns
                (1 = no floor visible in that column)
  rays          11 depth rays parallel to the floor from the camera, distance / depth_range
  telemetry     [x, y, yaw, collision] (tracked pose in the world frame)
  rgb, depth, segmentation   camera images, rendered on demand (slow; MUJOCO_GL=egl)

An episode ends with info["reason"]: "goal" (within goal_radius), "collision" (a bump sensor
fired), "tracking_lost" (only with gaps.end_on_tracking_loss), or "timeout" (truncated).
Reward: +5 at the goal, -1 on collision, plus the progress toward the goal in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sim import unicycle
from sim.camera import CameraIntrinsics
from sim.envspec import (
    EnvSpec,
    Ranges,
    Split,
    generate_with_cells,
    new_start_goal,
    sample_seed,
    shortest_path_length,
    split_of,
)
from sim.gaps import Gaps, GapState
from sim.render import CameraRenderer, Frames
from sim.robot.openbot import BODY
from sim.sensors import RayCaster, Telemetry, floor_boundary
from sim.world import Physics, World, build

ActionMode = Literal["wheels", "task", "residual"]
OBSERVATIONS = ("goal", "boundary", "rays", "telemetry", "rgb", "depth", "segmentation")
IMAGE_OBSERVATIONS = ("rgb", "depth", "segmentation")

# The body's numbers, from openbot.xml; module constants because the odometry reads them every step.
WHEEL_RADIUS = BODY.wheel_radius  # m
WHEEL_TRACK = BODY.track  # m between the wheel centres
SONAR_RANGE = BODY.sonar_range  # m: the rangefinder's cutoff, what the sonar reads without an echo
GOAL_REWARD, COLLISION_REWARD = 5.0, -1.0
#: Bound of distances and coordinates in the observation spaces (m); worlds span < 30 m.
MAX_RANGE = 100.0
#: The way to a goal is a detour when the shortest path is this many times the straight line.
DETOUR = 1.1


@dataclass(frozen=True)
class SimConfig:
    ranges: Ranges = field(default_factory=Ranges)
    split: Split = "train"
    action_mode: ActionMode = "wheels"
    observations: tuple[str, ...] = ("goal", "boundary", "rays")
    # 32 of the 160 columns (every 5th): one ray each, so the policy's observation stays cheap;
    # env.floor_boundary() gives every column on demand.
    boundary_columns: int = 32
    depth_rays: int = 11
    depth_range: float = 5.0  # m
    control_hz: float = 10.0
    physics: Physics = field(default_factory=Physics)
    max_steps: int = 400  # 40 s at 10 Hz
    goal_radius: float = 0.15  # m, as the OpenBot app
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    gaps: Gaps = field(default_factory=Gaps)
    ticks_per_rev: int = 20  # encoder slots per wheel revolution
    # Episodes drawn in one world before a reset builds the next (a new start and goal each, in
    # the same compiled model): a reset that builds costs ~2.6 ms (generate + compile), one that
    # reuses ~0.25 ms. Only resets without a seed or options reuse; reset(seed=...) and options
    # always build.
    episodes_per_world: int = 1
    # A training curriculum: the share of drawn episodes (no seed or options) whose way to the goal
    # is a detour (the shortest path at least DETOUR times the straight line), redrawing the start
    # and goal in the same world up to 20 times. A reactive policy fails mostly there
    # (docs/learner.md); 0 keeps the worlds' own share (about a quarter) and the RNG's draws.
    detour_fraction: float = 0.0

    def __post_init__(self) -> None:
        unknown = set(self.observations) - set(OBSERVATIONS)
        if unknown:
            raise ValueError(f"unknown observations {sorted(unknown)}; choose from {OBSERVATIONS}")
        if self.action_mode not in ("wheels", "task", "residual"):
            raise ValueError(f"action_mode {self.action_mode!r}: use 'wheels', 'task' or 'residual'")
        if not 1 <= self.boundary_columns <= self.intrinsics.width:
            raise ValueError(
                f"boundary_columns {self.boundary_columns} must be in [1, {self.intrinsics.width}]"
            )
        if self.episodes_per_world < 1:
            raise ValueError(f"episodes_per_world {self.episodes_per_world} must be >= 1")
        if not 0.0 <= self.detour_fraction <= 1.0:
            raise ValueError(f"detour_fraction {self.detour_fraction} must be in [0, 1]")
        steps = 1 / (self.control_hz * self.physics.timestep)
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(
                f"control period 1/{self.control_hz} s is not a whole number of "
                f"{self.physics.timestep} s physics steps; change control_hz or the timestep"
            )

    @property
    def substeps(self) -> int:
        return round(1 / (self.control_hz * self.physics.timestep))


def step_reward(progress: float, reason: str | None) -> float:
    """The env's reward; the learner's log rewards use the same terms."""
    if reason == "goal":
        return GOAL_REWARD + progress
    if reason == "collision":
        return COLLISION_REWARD + progress
    return progress


class ProceduralSimEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, config: SimConfig | None = None, render_mode: str | None = None, **overrides: Any
    ) -> None:
        cfg = replace(config or SimConfig(), **overrides) if overrides else (config or SimConfig())
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array' (the robot's camera)")
        self.config = cfg
        self.render_mode = render_mode
        cam = cfg.intrinsics
        self.metadata = {**self.metadata, "render_fps": cfg.control_hz}
        self._columns = cam.spaced_columns(cfg.boundary_columns)
        self._caster = RayCaster(cam, self._columns, cfg.depth_rays, cfg.depth_range)
        self._want = want = frozenset(cfg.observations)
        # What _observe computes, decided once (it runs every step).
        self._obs_goal = "goal" in want
        self._obs_boundary = "boundary" in want
        self._obs_rays = "rays" in want
        self._obs_telemetry = "telemetry" in want
        self._obs_images = bool(want.intersection(IMAGE_OBSERVATIONS))
        self._height = np.float32(cam.height)
        self._renderer: CameraRenderer | None = None
        self._nsub = cfg.substeps
        # Read by step() every control step: plain attributes, not lookups through the config.
        self._mode = cfg.action_mode
        self._goal_radius, self._max_steps = cfg.goal_radius, cfg.max_steps
        self._end_on_loss = cfg.gaps.end_on_tracking_loss

        obs: dict[str, spaces.Space] = {}
        if "goal" in self._want:
            obs["goal"] = spaces.Box(
                np.array([0.0, -math.pi], np.float32), np.array([MAX_RANGE, math.pi], np.float32)
            )
        if "boundary" in self._want:
            obs["boundary"] = spaces.Box(0.0, 1.0, (cfg.boundary_columns,), np.float32)
        if "rays" in self._want:
            obs["rays"] = spaces.Box(0.0, 1.0, (cfg.depth_rays,), np.float32)
        if "telemetry" in self._want:
            lim = np.array([MAX_RANGE, MAX_RANGE, math.pi, 1.0], np.float32)
            obs["telemetry"] = spaces.Box(-lim * np.array([1, 1, 1, 0], np.float32), lim, (4,), np.float32)
        if "rgb" in self._want:
            obs["rgb"] = spaces.Box(0, 255, (cam.height, cam.width, 3), np.uint8)
        if "depth" in self._want:
            obs["depth"] = spaces.Box(0.0, MAX_RANGE, (cam.height, cam.width), np.float32)
        if "segmentation" in self._want:
            obs["segmentation"] = spaces.Box(0, 1, (cam.height, cam.width), np.uint8)
        self.observation_space = spaces.Dict(obs)
        dim = 3 if cfg.action_mode == "task" else 2
        self.action_space = spaces.Box(-1.0, 1.0, (dim,), np.float32)
        self.world: World | None = None
        self._world_episodes = 0  # episodes run in the current world
        self._reusable = False  # whether the current world may serve further episodes
        self._cells: tuple[np.ndarray, np.ndarray] | None = None  # its start/goal cells, if drawn

    # --- episode -------------------------------------------------------------------------------

    def _curriculum(self, spec: EnvSpec) -> EnvSpec:
        """`spec`, or with probability detour_fraction a start and goal redrawn in the same world
        until the way between them is a detour (the last draw after 20 tries)."""
        cfg = self.config
        if cfg.detour_fraction == 0.0 or self.np_random.random() >= cfg.detour_fraction:
            return spec
        for _try in range(20):
            if shortest_path_length(spec) >= DETOUR * math.dist(spec.start[:2], spec.goal):
                break
            spec = new_start_goal(spec, self.np_random, self._cells, cfg.ranges)  # type: ignore[arg-type]
        return spec

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """New episode. options: {"spec": EnvSpec} or {"world_seed": int} build that world with its
        own start and goal; else a world of the configured split drawn from the env's RNG (so
        reset(seed=s) is reproducible), or, while the current drawn world has had fewer than
        `episodes_per_world` episodes and no seed is given, a new start and goal in it."""
        super().reset(seed=seed)
        options = options or {}
        cfg = self.config
        if seed is None and not options and self._reusable and self._world_episodes < cfg.episodes_per_world:
            spec = new_start_goal(self.world.spec, self.np_random, self._cells, cfg.ranges)  # type: ignore[arg-type]
            spec = self._curriculum(spec)
            self.world.spec = spec
            self.world.reset()
            self._world_episodes += 1
        else:
            if "spec" in options:
                spec = options["spec"]
                if not isinstance(spec, EnvSpec):
                    raise TypeError(f"options['spec'] must be a sim.envspec.EnvSpec, got {type(spec).__name__}")
                self._cells = None
            else:
                world_seed = options.get("world_seed")
                if world_seed is None:
                    world_seed = sample_seed(self.np_random, cfg.split)
                spec, self._cells = generate_with_cells(int(world_seed), cfg.ranges)
                if not options:
                    spec = self._curriculum(spec)
            self.world = build(spec, cfg.intrinsics, cfg.physics)
            self._world_episodes = 1
            # A world given as options (an evaluation episode, a hand-made room) is not reused:
            # the same options give the same episode.
            self._reusable = not options
        w = self.world
        self._m, self._d = w.model, w.data
        self._qpos, self._ctrl, self._sensordata = w.data.qpos, w.data.ctrl, w.data.sensordata
        s = w.sensor
        self._bump = (s["bump_front"].start, s["bump_back"].start)
        self._wheel = (int(w.wheel_qpos[0]), int(w.wheel_qpos[1]))
        self._gap = (
            GapState(cfg.gaps, self.np_random, cfg.physics.timestep, self._nsub) if cfg.gaps.active else None
        )
        self._steps = 0
        self._goal = spec.goal
        self._start = spec.start
        self._est = spec.start
        self._tracking = True
        self._collision = False
        self._odo = [0.0, 0.0, 0.0]
        self._enc_last = (0.0, 0.0)
        self._dist = math.dist(spec.start[:2], spec.goal)
        self._trajectory = [spec.start[:2]]
        obs = self._observe()
        return obs, {
            "world_seed": spec.seed,
            "split": split_of(spec.seed) if spec.seed is not None else None,
            "episode_in_world": self._world_episodes,
            "reason": None,
        }

    # The hot path: one call per control step beside ~40 us of physics, so it works on Python
    # floats and preallocated buffers (a numpy call on a 2-vector costs ~1 us, a float op ~30 ns).
    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        left, right = self._command(action)
        if self._gap is None:
            ctrl = self._ctrl
            ctrl[0], ctrl[1] = left, right
            mujoco.mj_step(self._m, self._d, self._nsub)
        else:
            for n, u in self._gap.actuate(np.array((left, right))):
                self._ctrl[:] = u
                mujoco.mj_step(self._m, self._d, n)
        self._steps += 1
        q = self._qpos
        x, y, yaw = q.item(0), q.item(1), q.item(3)
        self._integrate_odometry()
        if self._gap is None:
            self._est = (x, y, yaw)
        else:
            moved = math.dist((x, y), self._trajectory[-1])
            self._est, self._tracking = self._gap.estimate((x, y, yaw), moved)
        self._trajectory.append((x, y))
        sd = self._sensordata
        self._collision = bool(sd[self._bump[0]] > 0 or sd[self._bump[1]] > 0)
        dist = math.hypot(self._goal[0] - x, self._goal[1] - y)
        progress, self._dist = self._dist - dist, dist
        if dist < self._goal_radius:
            reason: str | None = "goal"
        elif self._collision:
            reason = "collision"
        elif not self._tracking and self._end_on_loss:
            reason = "tracking_lost"
        elif self._steps >= self._max_steps:
            reason = "timeout"
        else:
            reason = None
        obs = self._observe()
        terminated = reason is not None and reason != "timeout"
        return obs, step_reward(progress, reason), terminated, reason == "timeout", {"reason": reason}

    def _command(self, action: np.ndarray) -> tuple[float, float]:
        """Left and right wheel commands in [-1, 1]."""
        # tolist() gives Python floats (exactly the array's values) ten times faster than
        # unpacking numpy scalars.
        a = action.tolist() if isinstance(action, np.ndarray) else np.asarray(action, np.float64).tolist()
        if self._mode == "task":
            x, y, theta = (min(max(v, -1.0), 1.0) for v in a)
            return unicycle.task_to_wheels(x, y, theta)
        left, right = a
        if self._mode == "residual":
            _, alpha = unicycle.heading_to(self._est, self._goal)
            wl, wr = unicycle.wheels(alpha)
            left, right = wl + left, wr + right
        # max/min, unlike np.clip, are not NaN-preserving in both orders: NaN goes first.
        return min(max(left, -1.0), 1.0), min(max(right, -1.0), 1.0)

    def _integrate_odometry(self) -> None:
        q = self._qpos
        wl, wr = q.item(self._wheel[0]), q.item(self._wheel[1])
        dl = (wl - self._enc_last[0]) * WHEEL_RADIUS
        dr = (wr - self._enc_last[1]) * WHEEL_RADIUS
        self._enc_last = (wl, wr)
        o = self._odo
        ds, dth = (dl + dr) / 2, (dr - dl) / WHEEL_TRACK
        mid = o[2] + dth / 2
        o[0] += ds * math.cos(mid)
        o[1] += ds * math.sin(mid)
        o[2] += dth

    # --- observations --------------------------------------------------------------------------

    def _observe(self) -> dict[str, np.ndarray]:
        """Fresh arrays every step (a caller may keep them, e.g. in a replay buffer)."""
        out: dict[str, np.ndarray] = {}
        gap = self._gap
        if self._obs_goal:
            out["goal"] = np.array(unicycle.heading_to(self._est, self._goal), dtype=np.float32)
        if self._obs_boundary or self._obs_rays:
            caster = self._caster
            caster.cast(self.world)
            if self._obs_boundary:
                b = caster.boundary / self._height
                if gap is not None:
                    std = self.config.gaps.boundary_noise / self.config.intrinsics.height
                    b = gap.noisy(b, std, 0.0, 1.0).astype(np.float32, copy=False)
                out["boundary"] = b
            if self._obs_rays:
                r = caster.depth.copy()
                if gap is not None:
                    r = gap.noisy(r, self.config.gaps.depth_ray_noise, 0.0, 1.0).astype(np.float32)
                out["rays"] = r
        if self._obs_telemetry:
            e = self._est
            out["telemetry"] = np.array(
                [e[0], e[1], math.remainder(e[2], math.tau), self._collision], np.float32
            )
        if self._obs_images:
            want = self._want
            if "rgb" in want:
                out["rgb"] = self._camera().rgb(self.world)
            if "depth" in want or "segmentation" in want:
                depth, floor = self._camera().depth_floor(self.world)
                if "depth" in want:
                    out["depth"] = np.minimum(depth, MAX_RANGE)
                if "segmentation" in want:
                    out["segmentation"] = floor
        return out

    def _camera(self) -> CameraRenderer:
        if self._renderer is None:
            cam = self.config.intrinsics
            self._renderer = CameraRenderer(cam.width, cam.height)
        return self._renderer

    # --- on demand, for sim robots and the labeler ---------------------------------------------

    @property
    def world_spec(self) -> EnvSpec:
        if self.world is None:
            raise RuntimeError("no world yet: call reset()")
        return self.world.spec

    def frames(self) -> Frames:
        """RGB, depth (m) and ground-truth floor mask of the robot's camera now."""
        return self._camera().frames(self.world)

    def floor_boundary(self) -> np.ndarray:
        """The floor boundary row of every image column (int; image height = none)."""
        return floor_boundary(self.world)

    def trajectory(self) -> np.ndarray:
        return np.asarray(self._trajectory)

    @property
    def boundary_columns(self) -> np.ndarray:
        """The image columns (pixel indices) of the `boundary` observation, left to right."""
        return self._columns

    @property
    def pose_estimate(self) -> tuple[float, float, float]:
        """The tracked pose (x, y, yaw) as the phone reports it: the true one without gaps."""
        return self._est

    @property
    def tracking(self) -> bool:
        """Whether the phone's tracking holds (False: `pose_estimate` is stale)."""
        return self._tracking

    def telemetry(self) -> Telemetry:
        """Everything a robot's log records, with sensor noise of the gaps applied."""
        w, d, g = self.world, self._d, self._gap
        q = self._qpos
        cfg = self.config
        enc = np.array([q[w.wheel_qpos[0]], q[w.wheel_qpos[1]]]) / math.tau * cfg.ticks_per_rev
        sonar = float(w.read("sonar")[0])
        sonar = SONAR_RANGE if sonar < 0 else sonar
        gyro, acc = w.read("gyro").copy(), w.read("accelerometer").copy()
        if g is not None:
            gp = cfg.gaps
            enc = g.noisy(enc, gp.encoder_noise)
            sonar = float(g.noisy(np.array([sonar]), gp.sonar_noise, 0.02, SONAR_RANGE)[0])
            gyro, acc = g.noisy(gyro, gp.gyro_noise), g.noisy(acc, gp.accel_noise)
        speeds = (float(w.read("left_wheel_speed")[0]), float(w.read("right_wheel_speed")[0]))
        return Telemetry(
            time=float(d.time),
            pose=(float(q[0]), float(q[1]), math.remainder(float(q[3]), math.tau)),
            pose_estimate=self._est,
            tracking=self._tracking,
            odometry=(self._odo[0], self._odo[1], self._odo[2]),
            wheel_ticks=(round(float(enc[0])), round(float(enc[1]))),
            wheel_speed=speeds,
            sonar=sonar,
            bump_front=bool(w.read("bump_front")[0] > 0),
            bump_back=bool(w.read("bump_back")[0] > 0),
            gyro=tuple(float(v) for v in gyro),  # type: ignore[arg-type]
            accelerometer=tuple(float(v) for v in acc),  # type: ignore[arg-type]
            collision=self._collision,
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.world is None:
            return None
        return self._camera().rgb(self.world)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
