"""Shared fixtures of the sim tests. Rendering is headless (EGL), set before mujoco loads."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from sim.envspec import EnvSpec, Room, Shape


def room_spec(
    start: tuple[float, float, float],
    goal: tuple[float, float],
    obstacles: tuple[Shape, ...] = (),
    half: tuple[float, float] = (3.0, 2.0),
) -> EnvSpec:
    """One closed room [-hx, hx] x [-hy, hy] with 0.5 m walls of 0.1 m thickness."""
    hx, hy, t, h = half[0], half[1], 0.1, 0.5
    walls = (
        Shape("box", 0.0, hy, hx + t / 2, t / 2, h),
        Shape("box", 0.0, -hy, hx + t / 2, t / 2, h),
        Shape("box", hx, 0.0, t / 2, hy + t / 2, h),
        Shape("box", -hx, 0.0, t / 2, hy + t / 2, h),
    )
    return EnvSpec((Room(-hx, -hy, hx, hy),), walls, (), obstacles, start, goal, seed=None)


@pytest.fixture
def make_room():
    return room_spec
