"""The evaluation splits its success rate by the way to the goal: straight, or a detour."""

import math

from contracts.policy.unicycle import UnicyclePolicy
from services.learner import evaluate as E
from sim.env import DETOUR
from sim.envspec import generate, shortest_path_length, split_seeds


def episode(success: float, detour: float) -> dict[str, float]:
    return {"success": success, "goal_distance_m": 0.0, "collision": 1 - success, "rear_collision": 0.0,
            "spl": success, "steps": 10.0, "return": 0.0, "detour": detour}


def test_summary_splits_success_by_the_way_to_the_goal() -> None:
    s = E.summary([episode(1, 0), episode(1, 0), episode(0, 0), episode(0, 1), episode(1, 1)])
    assert s["detour_share"] == 0.4
    assert (s["success_straight"], s["success_detour"]) == (2 / 3, 0.5)
    assert "a detour away (2;" in E.table({"ours": s}) and "0.667 / 0.500" in E.table({"ours": s})
    # no detour among the worlds: no figure for it (figures are numbers, for the registry too)
    only = E.summary([episode(1, 0)])
    assert "success_detour" not in only and "1.000 / -" in E.table({"ours": only})


def test_an_episode_knows_whether_its_way_was_a_detour() -> None:
    seeds = split_seeds("eval", 6)
    policy = UnicyclePolicy()
    eps = E.episodes(policy, policy.spec, seeds)
    for s, e in zip(seeds, eps, strict=True):
        w = generate(s, E.EVAL_RANGES)
        assert e["detour"] == float(shortest_path_length(w) >= DETOUR * math.dist(w.start[:2], w.goal))
