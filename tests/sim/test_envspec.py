import math

import numpy as np
import pytest

from sim.envspec import (
    EVAL_SEED_OFFSET,
    ROBOT_RADIUS,
    EnvSpec,
    Ranges,
    Shape,
    clearance,
    generate,
    plan_path,
    sample_seed,
    split_of,
    split_seeds,
    validate,
)

SEEDS = [*split_seeds("train", 25), *split_seeds("eval", 15)]


def test_generation_is_deterministic_by_seed():
    for s in SEEDS[:10]:
        assert generate(s) == generate(s)
    assert len({generate(s) for s in SEEDS[:10]}) == 10


@pytest.mark.parametrize("seed", SEEDS)
def test_every_generated_episode_is_feasible(seed):
    spec = generate(seed)
    assert spec.seed == seed
    assert math.dist(spec.start[:2], spec.goal) >= 2.0
    path = plan_path(spec)
    # An independent check of the path against the exact geometry: every waypoint keeps the
    # robot's turning circle clear, waypoints are grid neighbours, and it joins start to goal.
    for x, y in path:
        assert clearance(spec, x, y) >= ROBOT_RADIUS
        assert any(r.x0 <= x <= r.x1 and r.y0 <= y <= r.y1 for r in spec.rooms)
    steps = np.hypot(*np.diff(np.asarray(path), axis=0).T)
    assert steps.max() <= 0.05 * math.sqrt(2) + 1e-9
    assert math.dist(path[0], spec.start[:2]) < 0.05 and math.dist(path[-1], spec.goal) < 0.05


def test_generated_worlds_vary_as_the_ranges_say():
    r = Ranges()
    specs = [generate(s, r) for s in SEEDS]
    assert {len(s.rooms) for s in specs} == set(range(r.rooms[0], r.rooms[1] + 1))
    kinds = {o.kind for s in specs for o in s.obstacles}
    assert kinds == {"box", "cylinder"}
    heights = [o.height for s in specs for o in s.obstacles]
    assert min(heights) >= r.obstacle_height[0] and max(heights) <= r.obstacle_height[1]
    assert any(h < 0.1 for h in heights), "some obstacles must be lower than the camera"
    multi = [s for s in specs if len(s.rooms) > 1]
    assert all(len(s.doors) >= len(s.rooms) - 1 for s in multi)


def test_ranges_can_pin_the_layout():
    spec = generate(3, Ranges(rooms=(2, 2), obstacles_per_room=(3, 3), cylinder_prob=1.0))
    assert len(spec.rooms) == 2 and len(spec.doors) >= 1
    assert all(o.kind == "cylinder" for o in spec.obstacles)


def test_train_and_eval_seeds_never_overlap():
    train, evals = set(split_seeds("train", 5000)), set(split_seeds("eval", 5000))
    assert not train & evals
    assert all(split_of(s) == "train" for s in train) and all(split_of(s) == "eval" for s in evals)
    rng = np.random.default_rng(0)
    assert all(split_of(sample_seed(rng, "eval")) == "eval" for _ in range(1000))
    assert all(split_of(sample_seed(rng, "train")) == "train" for _ in range(1000))
    with pytest.raises(ValueError):
        split_of(-1)
    assert min(evals) == EVAL_SEED_OFFSET


def test_spec_round_trips_through_a_dict():
    spec = generate(11)
    assert EnvSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="not an EnvSpec"):
        EnvSpec.from_dict({"rooms": []})


def test_validate_rejects_bad_explicit_specs(make_room):
    validate(make_room((-2.0, 0.0, 0.0), (2.0, 0.0)))
    with pytest.raises(ValueError, match="apart"):
        validate(make_room((-0.5, 0.0, 0.0), (0.5, 0.0)))
    wall = Shape("box", 0.0, 0.0, 0.05, 2.0, 0.5)  # splits the room in two
    with pytest.raises(ValueError, match="no path"):
        validate(make_room((-2.0, 0.0, 0.0), (2.0, 0.0), (wall,)))
    with pytest.raises(ValueError, match="not free"):
        validate(make_room((-2.0, 0.0, 0.0), (2.0, 0.0), (Shape("cylinder", 2.0, 0.0, 0.3, 0.3, 0.5),)))


def _layers(free: np.ndarray, source: tuple[int, int], until: tuple[int, int] | None) -> np.ndarray:
    """A plain breadth-first search, layer by layer: what `wavefront` must give."""
    dist = np.full(free.shape, -1, np.int32)
    dist[source] = 0
    layer, step = [source], 0
    while layer and not (until is not None and dist[until] >= 0):
        step += 1
        nxt = []
        for i, j in layer:
            for ni in range(i - 1, i + 2):
                for nj in range(j - 1, j + 2):
                    if 0 <= ni < free.shape[0] and 0 <= nj < free.shape[1] and free[ni, nj] and dist[ni, nj] < 0:
                        dist[ni, nj] = step
                        nxt.append((ni, nj))
        layer = nxt
    return dist


def test_wavefront_is_a_breadth_first_search_that_stops_at_its_target():
    from sim.envspec import wavefront

    rng = np.random.default_rng(0)
    for _ in range(300):
        h, w = (int(n) for n in rng.integers(1, 40, 2))
        free = rng.random((h, w)) > rng.uniform(0.0, 0.6)
        source = (int(rng.integers(h)), int(rng.integers(w)))
        until = (int(rng.integers(h)), int(rng.integers(w))) if rng.random() < 0.7 else None
        np.testing.assert_array_equal(wavefront(free, source, until), _layers(free, source, until))
    # stopped at the target's layer: cells beyond it are left unreached
    corridor = np.ones((1, 10), bool)
    assert wavefront(corridor, (0, 0), (0, 3)).tolist() == [[0, 1, 2, 3, -1, -1, -1, -1, -1, -1]]


def test_descend_walks_down_the_wavefront_to_its_source():
    from sim.envspec import descend, wavefront

    free = np.ones((6, 8), bool)
    free[1:5, 3] = False  # a wall to go round
    dist = wavefront(free, (2, 0))
    path = descend(dist, (2, 7))
    assert path[0].tolist() == [2, 7] and path[-1].tolist() == [2, 0]
    assert [dist[i, j] for i, j in path] == list(range(dist[2, 7], -1, -1))  # one step nearer each time
    assert (np.abs(np.diff(path, axis=0)) <= 1).all() and all(free[i, j] for i, j in path[1:])
    with pytest.raises(ValueError, match="no neighbour"):
        descend(np.array([[5, -1], [-1, -1]], np.int32), (0, 0))
