import itertools
import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from sim import unicycle
from sim.env import DETOUR, ProceduralSimEnv, SimConfig
from sim.envspec import EVAL_SEED_OFFSET, Shape, generate, shortest_path_length, split_of, validate
from sim.gaps import Gaps, GapState
from sim.robot.openbot import BODY
from sim.vec import VecProceduralSim


@pytest.mark.parametrize("mode", ["wheels", "task", "residual"])
def test_env_checker_passes(mode):
    env = gymnasium.make(sim.ENV_ID, action_mode=mode, observations=("goal", "boundary", "rays", "telemetry"))
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_env_checker_passes_with_images_and_render():
    env = gymnasium.make(
        sim.ENV_ID, observations=("goal", "rgb", "depth", "segmentation"), render_mode="rgb_array"
    )
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs["rgb"].shape == (90, 160, 3) and obs["depth"].shape == (90, 160)
    assert set(np.unique(obs["segmentation"])) <= {0, 1} and obs["segmentation"].any()
    assert env.render().shape == (90, 160, 3)
    env.close()


def test_unicycle_model_is_eq_1():
    assert unicycle.wheels(0.0) == pytest.approx((1 / math.sqrt(2), 1 / math.sqrt(2)))
    vl, vr = unicycle.wheels(math.pi / 2)  # goal to the left: turn left on the spot
    assert vl == pytest.approx(-1 / math.sqrt(2)) and vr == pytest.approx(1 / math.sqrt(2))
    assert unicycle.wheels(math.pi) == pytest.approx((-1 / math.sqrt(2), -1 / math.sqrt(2)))
    assert unicycle.heading_to((0, 0, math.pi / 2), (1, 0)) == pytest.approx((1.0, -math.pi / 2))


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_unicycle_turns_toward_the_goal_and_reaches_it(make_room, side):
    # Goal 2.5 m away, 90 degrees to one side of the robot's heading.
    spec = make_room((-1.0, -1.2 * side, 0.0), (-1.0, 1.3 * side))
    env = ProceduralSimEnv(action_mode="residual", observations=("goal",))
    obs, _ = env.reset(options={"spec": spec})
    angles = [obs["goal"][1]]
    assert angles[0] == pytest.approx(side * math.pi / 2, abs=1e-3)
    for _ in range(100):
        obs, reward, term, trunc, info = env.step(np.zeros(2))
        angles.append(obs["goal"][1])
        if term or trunc:
            break
    assert info["reason"] == "goal" and term and not trunc
    assert reward > 5.0
    assert abs(angles[3]) < abs(angles[0]) - 0.5, "it must turn toward the goal first"
    assert env.telemetry().pose[2] * side > 1.0, "it turned to the goal's side"


def test_collision_front_and_back_are_detected(make_room):
    env = ProceduralSimEnv(observations=("goal", "telemetry"))
    spec = make_room((2.0, 0.0, 0.0), (-1.0, 0.0))  # wall 1 m ahead
    env.reset(options={"spec": spec})
    for _ in range(40):
        obs, reward, term, _, info = env.step(np.array([1.0, 1.0]))
        if term:
            break
    t = env.telemetry()
    assert info["reason"] == "collision" and t.bump_front and not t.bump_back and t.collision
    assert obs["telemetry"][3] == 1.0 and reward < 0
    env.reset(options={"spec": make_room((-2.0, 0.0, 0.0), (1.0, 0.0))})  # wall 1 m behind
    for _ in range(40):
        _, _, term, _, info = env.step(np.array([-1.0, -1.0]))
        if term:
            break
    t = env.telemetry()
    assert info["reason"] == "collision" and t.bump_back and not t.bump_front


def test_obstacle_collision_and_timeout(make_room):
    box = Shape("box", 0.0, 0.0, 0.2, 0.2, 0.05)  # lower than the camera, still in the way
    env = ProceduralSimEnv(max_steps=30)
    env.reset(options={"spec": make_room((-1.0, 0.0, 0.0), (1.5, 1.5), (box,))})
    for _ in range(30):
        _, _, term, trunc, info = env.step(np.array([0.8, 0.8]))
        if term or trunc:
            break
    assert info["reason"] == "collision"
    env.reset(options={"spec": make_room((-1.0, 0.0, 0.0), (1.5, 1.5))})
    for k in range(30):
        _, _, term, trunc, info = env.step(np.zeros(2))
        assert term is False and trunc is (k == 29)
    assert info["reason"] == "timeout"


def test_task_space_interface(make_room):
    env = ProceduralSimEnv(action_mode="task", observations=("goal",))
    env.reset(options={"spec": make_room((-2.0, 0.0, 0.0), (2.0, 0.0))})
    for _ in range(10):
        env.step(np.array([1.0, 0.0, 0.0]))
    x, y, yaw = env.telemetry().pose
    assert x > -2.0 + 0.3 and abs(y) < 0.02 and abs(yaw) < 0.02
    for _ in range(5):
        env.step(np.array([0.0, 0.0, 0.5]))  # turn left on the spot
    x2, _, yaw2 = env.telemetry().pose
    assert yaw2 > 0.5 and abs(x2 - x) < 0.05


def test_motor_model_speed_and_odometry(make_room):
    env = ProceduralSimEnv(observations=("goal",))
    env.reset(options={"spec": make_room((-2.5, 0.0, 0.0), (2.0, 0.0))})
    for _ in range(20):
        env.step(np.array([1.0, 1.0]))
    t = env.telemetry()
    speed = BODY.wheel_radius * np.mean(t.wheel_speed)
    assert 0.4 < speed < 0.66, "TT motor at full PWM: about 0.5-0.6 m/s"
    assert t.odometry[0] == pytest.approx(t.pose[0] + 2.5, abs=0.02)
    assert t.wheel_ticks[0] > 0 and t.gyro[2] == pytest.approx(0.0, abs=1e-3)
    assert t.accelerometer[2] == pytest.approx(9.81, abs=0.2)


def test_episodes_are_deterministic_by_seed():
    def rollout(seed):
        env = ProceduralSimEnv(action_mode="residual")
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(1)
        out = [obs["boundary"]]
        for _ in range(30):
            obs, *_ = env.step(rng.uniform(-0.3, 0.3, 2))
            out.append(obs["boundary"])
        return info["world_seed"], np.array(out), env.telemetry().pose

    a, b = rollout(5), rollout(5)
    assert a[0] == b[0] and np.array_equal(a[1], b[1]) and a[2] == b[2]
    assert rollout(6)[0] != a[0]


def test_split_decides_which_seeds_an_env_draws():
    env = ProceduralSimEnv(split="eval", observations=("goal",))
    seeds = [env.reset(seed=s)[1]["world_seed"] for s in range(5)]
    assert all(split_of(s) == "eval" for s in seeds)
    _, info = env.reset(options={"world_seed": 42})
    assert info["world_seed"] == 42 and info["split"] == "train"


def test_episodes_per_world_reuses_the_compiled_world_with_new_starts_and_goals():
    def episodes(seed):
        env = ProceduralSimEnv(observations=("goal",), episodes_per_world=3)
        out = [(*env.reset(seed=seed), env.world_spec, env.world.model)]
        out += [(*env.reset(), env.world_spec, env.world.model) for _ in range(4)]
        return out

    out = episodes(7)
    infos = [info for _, info, _, _ in out]
    assert [i["episode_in_world"] for i in infos] == [1, 2, 3, 1, 2]
    assert len({i["world_seed"] for i in infos[:3]}) == 1 and infos[3]["world_seed"] != infos[0]["world_seed"]
    models = [m for *_, m in out]
    assert models[0] is models[1] is models[2] and models[3] is not models[0]
    first = generate(infos[0]["world_seed"])
    specs = [spec for _, _, spec, _ in out]
    assert specs[0] == first
    for spec in specs[1:3]:
        assert (spec.walls, spec.obstacles, spec.colors) == (first.walls, first.obstacles, first.colors)
        assert (spec.start, spec.goal) != (first.start, first.goal)
    again = episodes(7)
    assert [s for _, _, s, _ in again] == specs, "the same seed gives the same episodes"


def test_reused_worlds_keep_start_and_goal_feasible():
    env = ProceduralSimEnv(observations=("goal",), episodes_per_world=6)
    env.reset(seed=3)
    for _ in range(5):
        env.reset()
        spec = env.world_spec
        validate(spec)  # start and goal free, connected, at least 2 m apart
        t = env.telemetry()
        assert t.pose[:2] == pytest.approx(spec.start[:2], abs=0.01), "the robot stands at the new start"


def test_evaluation_episodes_stay_the_same_with_reused_worlds():
    env = ProceduralSimEnv(observations=("goal", "boundary"), episodes_per_world=5)
    ref = generate(EVAL_SEED_OFFSET + 4)
    obs, info = env.reset(options={"world_seed": EVAL_SEED_OFFSET + 4})
    assert env.world_spec == ref and info["episode_in_world"] == 1
    env.reset()
    assert env.world_spec.seed != ref.seed, "an evaluation world is not reused for training episodes"
    obs2, _ = env.reset(options={"world_seed": EVAL_SEED_OFFSET + 4})
    assert env.world_spec == ref and all(np.array_equal(obs[k], obs2[k]) for k in obs)


def detour_share(env: ProceduralSimEnv, episodes: int) -> float:
    detours = 0
    for _ in range(episodes):
        env.reset()
        w = env.world_spec
        validate(w)
        detours += shortest_path_length(w) >= DETOUR * math.dist(w.start[:2], w.goal)
    return detours / episodes


def test_the_detour_curriculum_draws_detours_for_training_only():
    plain = ProceduralSimEnv(observations=("goal",), episodes_per_world=4)
    hard = ProceduralSimEnv(observations=("goal",), episodes_per_world=4, detour_fraction=1.0)
    plain.reset(seed=1)
    hard.reset(seed=1)
    assert detour_share(plain, 40) < 0.5 < 0.8 < detour_share(hard, 40)
    # a given world keeps its own start and goal, so evaluation episodes are the same with it
    hard.reset(options={"world_seed": EVAL_SEED_OFFSET + 4})
    assert hard.world_spec == generate(EVAL_SEED_OFFSET + 4)
    with pytest.raises(ValueError, match="detour_fraction"):
        SimConfig(detour_fraction=1.5)


def test_config_errors_say_what_to_do():
    with pytest.raises(ValueError, match="unknown observations"):
        SimConfig(observations=("lidar",))
    with pytest.raises(ValueError, match="whole number"):
        SimConfig(control_hz=7.0)
    with pytest.raises(ValueError, match="episodes_per_world"):
        SimConfig(episodes_per_world=0)
    with pytest.raises(RuntimeError, match="reset"):
        ProceduralSimEnv().step(np.zeros(2))


def test_vectorised_env_batches_and_autoresets():
    vec = VecProceduralSim(8, max_steps=5)
    obs, info = vec.reset(seed=100)
    assert (
        obs["boundary"].shape == (8, 32)
        and obs["rays"].shape == (8, 11)
        and len(set(info["world_seed"])) == 8
    )
    for _k in range(5):
        obs, rew, term, trunc, infos = vec.step(np.full((8, 2), 0.1))
    assert rew.shape == (8,) and (term | trunc).all(), "every env ended by timeout or earlier"
    assert set(infos["final_obs"]) == set(range(8))
    assert all(len(pose) == 3 and tracking for pose, tracking in infos["final_pose"].values())
    obs, *_ = vec.step(np.zeros((8, 2)))  # new episodes running
    assert np.isfinite(obs["goal"]).all()
    reuse = VecProceduralSim(4, max_steps=3, episodes_per_world=2)
    _, info = reuse.reset(seed=100)
    for _k in range(3):
        *_, infos = reuse.step(np.zeros((4, 2)))
    assert set(infos["final_obs"]) == set(range(4))
    assert [e.world_spec.seed for e in reuse.envs] == list(info["world_seed"]), "autoreset reuses the world"
    vec2 = VecProceduralSim(8, max_steps=5)
    obs2, _ = vec2.reset(seed=100)
    ref, _ = VecProceduralSim(8, max_steps=5).reset(seed=100)
    assert all(np.array_equal(obs2[k], ref[k]) for k in ref)


# --- the gaps to a real robot -------------------------------------------------------------------


def _drive(make_room, gaps, action, steps):
    env = ProceduralSimEnv(observations=("goal", "telemetry"), gaps=gaps)
    env.reset(seed=0, options={"spec": make_room((-2.5, 0.0, 0.0), (2.5, 0.0))})
    out = [env.step(np.asarray(action)) for _ in range(steps)]
    return env, out


def test_dead_band_and_gain_mismatch(make_room):
    env, _ = _drive(make_room, Gaps(dead_band=0.3), [0.25, 0.25], 10)
    assert env.telemetry().pose[0] == pytest.approx(-2.5, abs=1e-3)
    env, _ = _drive(make_room, Gaps(wheel_gain=(0.8, 1.0)), [0.8, 0.8], 10)
    assert env.telemetry().pose[2] > 0.1, "a weaker left wheel curves the robot left"


def test_actuation_delay(make_room):
    env, _ = _drive(make_room, Gaps(delay_s=0.2), [1.0, 1.0], 2)
    assert env.telemetry().pose[0] == pytest.approx(-2.5, abs=1e-3), "nothing moves for 0.2 s"
    env.step(np.array([1.0, 1.0]))
    assert env.telemetry().pose[0] > -2.5 + 0.01
    env, _ = _drive(make_room, Gaps(delay_s=0.05), [1.0, 1.0], 1)  # half a step
    moved_half = env.telemetry().pose[0] + 2.5
    env, _ = _drive(make_room, Gaps(), [1.0, 1.0], 1)
    assert 0 < moved_half < env.telemetry().pose[0] + 2.5


def test_delay_spread_draws_a_delay_per_episode():
    rng = np.random.default_rng(0)
    states = [GapState(Gaps(delay_s=0.1, delay_spread_s=0.1), rng, 0.02, 5) for _ in range(50)]
    delays = {s.delay_steps * 5 + s.delay_sub for s in states}  # in 0.02 s substeps
    assert len(delays) > 3 and min(delays) >= 0 and max(delays) <= 10  # 0 to 0.2 s
    fixed = GapState(Gaps(delay_s=0.1), rng, 0.02, 5)
    assert (fixed.delay_steps, fixed.delay_sub) == (1, 0)


def test_pose_noise_drift_and_tracking_loss(make_room):
    env, out = _drive(make_room, Gaps(pose_noise=(0.02, 0.01), pose_drift=(0.05, 0.02)), [0.6, 0.6], 20)
    t = env.telemetry()
    err = math.dist(t.pose[:2], t.pose_estimate[:2])
    assert 0 < err < 0.5
    env, out = _drive(make_room, Gaps(tracking_loss_rate=5.0, tracking_loss_s=(0.5, 0.5)), [0.6, 0.6], 30)
    frozen = [o[0]["telemetry"][:2] for o in out]
    tracking = []
    env.reset(seed=0, options={"spec": make_room((-2.5, 0.0, 0.0), (2.5, 0.0))})
    for _ in range(30):
        env.step(np.array([0.6, 0.6]))
        tracking.append(env.telemetry().tracking)
    assert not all(tracking) and any(tracking)
    assert any(np.array_equal(a, b) for a, b in itertools.pairwise(frozen)), "pose freezes"
    env, out = _drive(make_room, Gaps(tracking_loss_rate=50.0, end_on_tracking_loss=True), [0.6, 0.6], 5)
    assert any(o[4]["reason"] == "tracking_lost" and o[2] for o in out)


def test_sensor_noise(make_room):
    gaps = Gaps(sonar_noise=0.05, gyro_noise=0.01, depth_ray_noise=0.02, boundary_noise=1.0)
    env = ProceduralSimEnv(gaps=gaps)
    obs, _ = env.reset(seed=0, options={"spec": make_room((-2.5, 0.0, 0.0), (2.5, 0.0))})
    clean = ProceduralSimEnv()
    ref, _ = clean.reset(seed=0, options={"spec": make_room((-2.5, 0.0, 0.0), (2.5, 0.0))})
    assert not np.array_equal(obs["rays"], ref["rays"]) and np.all((obs["rays"] >= 0) & (obs["rays"] <= 1))
    assert np.abs(obs["boundary"] - ref["boundary"]).max() < 5 / 90
    sonars = [env.telemetry().sonar for _ in range(5)]
    assert len(set(sonars)) > 1
