"""One simulated robot's episodes, off the bus: a ProceduralSim world, the app (RobotApp) on the sim's
adapters, the simulated worker, and the review rule. The sim clock: a step is 100 ms of recording time
from a wall-clock base taken at the start, however fast the process steps it.

In policy mode the control policy's features are the simulator's floor boundary (ground truth, as in the
learner's training), or, given a perception backbone, the boundary the backbone computes from the camera
image the app grabbed (the robot's own stack: camera -> JPEG -> backbone -> boundary -> policy).

The world (env, adapters, sim worker) is a `Rig`, lent by the process's `RigPool` for one episode only: an
idle robot holds no simulator, so a process of a thousand robots has only as many worlds as drive at once."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from contracts.policy.worlds import WorldPlan, episode_seed
from robots.app import episode as E
from robots.app.ekf import PoseEKF
from robots.app.policy import PolicyDriver, PolicyRunner
from robots.app.runner import RobotApp
from robots.sim.adapters import BATTERY_FULL_V, SimBody, SimCamera, SimPose
from robots.sim.worker import SimWorker
from sim.env import ProceduralSimEnv

STEP_NS = 100_000_000  # the sim's 10 Hz control step


class Rig:
    """One simulated world and the robot's adapters in it, with the sim worker who drives it."""

    def __init__(self, plan: WorldPlan, camera: bool, depth: bool = True):
        self.plan, self.has_camera, self.has_depth = plan, camera, camera and depth
        self.env = ProceduralSimEnv(plan.config(), render_mode="rgb_array" if camera else None)
        self.body = SimBody(self.env)
        self.pose = SimPose(self.body)
        self.worker = SimWorker(self.body)
        self.camera = SimCamera(self.env, depth=self.has_depth) if camera else None

    def close(self) -> None:
        self.env.close()


class RigPool:
    """The rigs of a process, made when first needed and reused by whichever robot drives next."""

    def __init__(self) -> None:
        self._free: list[Rig] = []
        self._lock = threading.Lock()
        self.made = 0

    def take(self, plan: WorldPlan, camera: bool, depth: bool = True) -> Rig:
        with self._lock:
            for i, rig in enumerate(self._free):
                if rig.plan == plan and rig.has_camera == camera and rig.has_depth == (camera and depth):
                    return self._free.pop(i)
            self.made += 1
        return Rig(plan, camera, depth)

    def give(self, rig: Rig) -> None:
        with self._lock:
            self._free.append(rig)

    def close(self) -> None:
        with self._lock:
            rigs, self._free = self._free, []
        for rig in rigs:
            rig.close()


class SimDrive:
    def __init__(self, user: str, robot: str, index: int, seed: int = 0, plan: WorldPlan | None = None,
                 camera: bool = False, max_duration_s: float = 120.0, std_bound_m: float = 0.5,
                 pool: RigPool | None = None, depth: bool = True, waypoints: bool | None = None):
        """waypoints: policy episodes drive toward waypoints from the robot's own map, or straight at the
        goal; unset: as each policy was trained (PolicyDriver)."""
        self.user, self.robot, self.index, self.seed = user, robot, index, seed
        self.waypoints = waypoints
        self.plan = plan or WorldPlan()
        self.camera = camera
        self.depth = depth  # with the camera: record the depth rendered with each frame (/camera/depth)
        self.pool = pool or RigPool()
        self.rig: Rig | None = None  # lent for the episode in progress
        self.volts = BATTERY_FULL_V  # this robot's battery, whichever rig it is driven in
        self.max_duration_s, self.std_bound_m = max_duration_s, std_bound_m
        self.episodes = 0  # started so far: the next episode's number
        self.steps = 0  # sim steps driven, all episodes
        self.app: RobotApp | None = None
        self.now_ns = 0
        self.world_seed = 0

    @property
    def env(self) -> ProceduralSimEnv | None:
        return self.rig.env if self.rig else None

    def _take_rig(self) -> Rig:
        if self.rig is None:
            self.rig = self.pool.take(self.plan, self.camera, self.depth)
            self.rig.body.volts = self.volts
        return self.rig

    def _give_rig(self) -> None:
        """The episode is over: the world goes back to the pool (the app keeps its recording)."""
        if self.rig is not None:
            self.volts = self.rig.body.volts
            self.pool.give(self.rig)
            self.rig = None

    def begin(self, request_id: str, claim_id: str, policy: str, task: str, network_ok: Callable[[], bool],
              runner: PolicyRunner | None = None, backbone: tuple[str, PolicyRunner] | None = None) -> list[str]:
        """Place the robot in the episode's world, pass the checks, start toward the worker's goal.
        backbone: (perception version, model) whose boundary on the camera image the policy reads instead of the
        simulator's (the drive must have the camera). Returns the failed checks (none: driving)."""
        if backbone is not None and not self.camera:
            raise ValueError(f"{self.robot}: a perception backbone needs the camera; make the SimDrive with camera")
        n = self.episodes
        self.episodes += 1
        s = episode_seed(self.seed, self.index, n)
        rig = self._take_rig()
        obs, info = rig.env.reset(seed=s)
        spec = rig.env.world_spec
        self.world_seed = int(info["world_seed"])
        rig.body.reset(obs)
        mode = "teleop" if policy == "teleop" else "policy"
        rig.worker.plan(spec, mode, np.random.default_rng(s + 1))
        policies = {}
        if runner is not None and backbone is not None:
            policies[policy] = PolicyDriver(runner, policy, backbone=backbone[1], backbone_version=backbone[0],
                                            waypoints=self.waypoints)
        elif runner is not None:
            policies[policy] = PolicyDriver(runner, policy, features=rig.body.boundary, waypoints=self.waypoints)
        # A new app per episode: the robot is placed anew, so the pose filter starts from the tracker again.
        self.app = app = RobotApp(self.user, self.robot, rig.body, rig.worker, rig.pose, rig.camera, policies,
                                  PoseEKF(std_bound_m=self.std_bound_m),
                                  episode=E.Episode(max_duration_s=self.max_duration_s))
        self.now_ns = max(time.time_ns(), self.now_ns + STEP_NS)
        app.tick(self.now_ns)
        app.begin(request_id, claim_id, policy, task)
        results = app.check(network_ok())
        if app.ep.phase != E.Phase.ARMED:
            self._give_rig()
            return [r.name for r in results if not r.ok]
        # The worker places the goal where the world's goal is, measured from the robot as it stands.
        x0, y0, yaw0 = spec.start
        dx, dy = spec.goal[0] - x0, spec.goal[1] - y0
        c, si = math.cos(yaw0), math.sin(yaw0)
        app.start((c * dx + si * dy, -si * dx + c * dy), self.now_ns)
        return []

    def step(self) -> bool:
        """One control step; False once the episode has stopped or was discarded."""
        app = self.app
        assert app is not None
        self.now_ns += STEP_NS
        self.steps += 1
        recording = app.ep.phase == E.Phase.DRIVING  # the app records this step's frame (the stopping one too)
        phase = app.tick(self.now_ns).phase
        camera = self.rig.camera if self.rig is not None else None
        if recording and camera is not None and app.recorder is not None:
            depth = camera.depth_at(self.now_ns)
            if depth is not None:  # the depth image rendered with the frame the app just recorded, at its time
                app.recorder.depth(self.now_ns, depth)
        return phase == E.Phase.DRIVING

    def review(self) -> bytes | None:
        """The sim worker's review rule: keep every recording the app lets them keep; after an operator
        release at the goal they name it goal_reached. None: discarded (the claim is to be released).
        The rig goes back to the pool."""
        assert self.app is not None
        app = self.app
        at_goal = self.rig is not None and self.rig.worker.stopped_at_goal
        self._give_rig()
        if app.ep.phase != E.Phase.STOPPED or not app.ep.uploadable:
            if app.ep.phase == E.Phase.STOPPED:
                app.review(keep=False)
            return None
        reason = "goal_reached" if app.ep.stop_reason == "operator_release" and at_goal else None
        return app.review(keep=True, stop_reason=reason)

    def abandon(self) -> None:
        """The process stops mid-episode: the unfinished recording is thrown away."""
        if self.app is not None and self.app.ep.phase == E.Phase.DRIVING:
            self.app.ep = E.Episode(E.Phase.DISCARDED, claim_id=self.app.ep.claim_id, discard_reason="process stopped")
        self._give_rig()

    def close(self) -> None:
        if self.rig is not None:
            self.rig.close()
            self.rig = None
