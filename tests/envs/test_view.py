"""Moving obstacles and unseen maps: the egocentric window (``view={"radius": r}``) at the map's corners and edges, and
the goal offset."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401 - registers the ids
from envs import GridNavEnv
from envs.view import OFFSET_SCALE

#: 3x4: S top-left, G bottom-right, one obstacle at (1, 1).
TINY = "S...\n.#..\n...G\n"


def test_full_view_is_todays_observation():
    for kwargs in ({}, {"encoding": "onehot"}, {"observe_heading": True}):
        default = GridNavEnv(map="m2", **kwargs)
        full = GridNavEnv(map="m2", view="full", **kwargs)
        assert default.observation_space == full.observation_space
        np.testing.assert_array_equal(default.reset(seed=0)[0], full.reset(seed=0)[0])


def test_window_at_the_top_left_corner_reads_outside_cells_as_obstacles():
    env = GridNavEnv(map=TINY, view={"radius": 1})
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (3, 3, 3)
    np.testing.assert_array_equal(obs[0], [[-1, -1, -1],
                                           [-1, 1, 0],
                                           [-1, 0, -1]])
    np.testing.assert_allclose(obs[1], np.full((3, 3), 2 / OFFSET_SCALE))  # goal 2 rows down
    np.testing.assert_allclose(obs[2], np.full((3, 3), 3 / OFFSET_SCALE))  # and 3 columns right


def test_window_at_the_bottom_right_corner_and_an_edge():
    env = GridNavEnv(map=TINY, view={"radius": 2}, on_collision="stay")
    env.reset(seed=0)
    for action in (3, 3, 3, 1):  # right x3 to (0,3), down to (1,3) on the right edge
        obs, *_ = env.step(action)
    assert env.position == (1, 3)
    np.testing.assert_array_equal(obs[0], [[-1, -1, -1, -1, -1],
                                           [0, 0, 0, -1, -1],
                                           [-1, 0, 1, -1, -1],
                                           [0, 0, 0.5, -1, -1],
                                           [-1, -1, -1, -1, -1]])
    assert obs[1, 0, 0] == pytest.approx(1 / OFFSET_SCALE) and obs[2, 0, 0] == 0.0


def test_onehot_window_pads_the_obstacle_plane_only():
    env = GridNavEnv(map=TINY, view={"radius": 1}, encoding="onehot", observe_heading=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3 + 1 + 2, 3, 3)  # obstacle, goal, agent, heading, two offsets
    np.testing.assert_array_equal(obs[0], [[1, 1, 1], [1, 0, 0], [1, 0, 1]])
    assert obs[2, 1, 1] == 1.0 and obs[1].sum() == 0.0 and obs[3].sum() == 0.0


def test_far_goals_clip_the_offset_and_the_shape_is_the_same_on_every_map():
    small = gym.make("GridNav-v0", map="random:9x9:0.1:0", view={"radius": 2})
    large = gym.make("GridNav-v0", map="random:40x40:0.1:0", view={"radius": 2})
    assert small.observation_space == large.observation_space
    obs, _ = large.reset(seed=0)
    assert obs[-2, 0, 0] == 1.0 and obs[-1, 0, 0] == 1.0  # 39 cells away, clipped at +1


def test_movers_show_in_the_window():
    env = GridNavEnv(map="; patrol: 0,2 0,3\nS...\n...G\n", n_movers=1, view={"radius": 2})
    obs, _ = env.reset(seed=0)
    assert obs[0, 2, 4] == -0.5  # the mover at (0,2): two columns right of the robot at the window's centre


@pytest.mark.parametrize("view", [{"radius": 0}, {"radius": True}, {"size": 2}, "partial", {"radius": 2.0}])
def test_a_bad_view_is_a_value_error_naming_the_option(view):
    with pytest.raises(ValueError, match=r"^view must be"):
        GridNavEnv(map=TINY, view=view)


def test_a_map_drawn_at_each_reset_follows_the_seed():
    env = GridNavEnv(map="random:9x9:0.3")
    env.reset(seed=5)
    first = env.grid.obstacles.copy()
    env.reset()
    second = env.grid.obstacles.copy()
    env.reset(seed=5)
    assert not np.array_equal(first, second)
    np.testing.assert_array_equal(env.grid.obstacles, first)
    assert GridNavEnv(map="random:9:9:0.3").map_draw == (9, 9, 0.3)


def test_a_bad_map_distribution_is_a_map_error():
    from envs import MapError

    with pytest.raises(MapError, match=r"random:9x9:1\.5: density must be in \[0, 1\)"):
        GridNavEnv(map="random:9x9:1.5")
