"""The coverage task: CoverageEnv's rewards, ending and measures, and the boustrophedon planner on known maps."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs  # noqa: F401 - registers the ids
from envs import load_map, random_map
from envs.coverage import COVERED, ROBOT, UNCOVERED, CoverageEnv, boustrophedon_tour, coverage_optimum
from envs.planning import count_turns, path_actions

OPEN_3X3 = "S..\n...\n..G\n"
CORRIDOR = "G.S..\n"  # S in the middle of a row: one end must be walked twice
WALLED = "S.G#.\n...#.\n"  # the right column is cut off: it is not part of the task


@pytest.mark.parametrize(("text", "expected"), [
    (OPEN_3X3, {"cells": 9, "lower_bound": 8, "tour_length": 8, "tour_turns": 4}),
    (CORRIDOR, {"cells": 5, "lower_bound": 4, "tour_length": 6, "tour_turns": 1}),
    (WALLED, {"cells": 6, "lower_bound": 5, "tour_length": 5, "tour_turns": 4}),
])
def test_coverage_optimum_on_known_small_maps(text, expected):
    assert coverage_optimum(text) == expected


def test_the_open_grid_is_swept_column_by_column():
    assert boustrophedon_tour(load_map(OPEN_3X3)) == [(0, 0), (1, 0), (2, 0), (2, 1), (1, 1), (0, 1), (0, 2),
                                                      (1, 2), (2, 2)]


@pytest.mark.parametrize("along", ["columns", "rows"])
@pytest.mark.parametrize("spec", ["m1", "m2", *(random_map(9, 9, 0.3, seed) for seed in range(5))])
def test_the_tour_visits_every_free_cell_one_move_at_a_time(spec, along):
    grid = load_map(spec)
    reachable = set(grid.free_cells())
    tour = boustrophedon_tour(grid, along)
    assert tour[0] == grid.start
    for a, b in itertools.pairwise(tour):
        assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 and grid.is_free(b)
    optimum = coverage_optimum(grid)
    assert set(tour) <= reachable and len(set(tour)) == optimum["cells"]
    assert optimum["lower_bound"] <= optimum["tour_length"] <= len(tour) - 1


def test_m1_and_m2_coverage_figures():
    assert coverage_optimum("m1") == {"cells": 42, "lower_bound": 41, "tour_length": 69, "tour_turns": 21}
    assert coverage_optimum("m2") == {"cells": 48, "lower_bound": 47, "tour_length": 74, "tour_turns": 23}
    assert len(boustrophedon_tour(load_map("m1"), "columns")) - 1 == 73  # M1's streets run along its rows


def test_following_the_tour_covers_everything_and_ends_the_episode():
    env = gym.make("GridNav-Coverage-v0")
    env.reset(seed=0)
    tour = boustrophedon_tour(env.unwrapped.grid, "rows")
    total = 0.0
    for action in path_actions(tour):
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
    assert (terminated, truncated, info["is_success"], info["coverage"]) == (True, False, True, 1.0)
    assert total == 41.0 and info["covered"] == 42
    assert (info["steps"], info["turns"]) == (69, count_turns(tour)) == (69, 21)


def test_rewards_new_cells_only_and_collisions_cost_one():
    env = CoverageEnv(map=OPEN_3X3)
    obs, info = env.reset(seed=0)
    assert obs[0, 0] == ROBOT and (obs == UNCOVERED).sum() == 8 and info["coverage"] == pytest.approx(1 / 9)
    assert env.step(1)[1] == 1.0  # down: a new cell
    obs, reward, terminated, _, info = env.step(0)  # back up: covered already
    assert (reward, terminated, obs[1, 0]) == (0.0, False, COVERED)
    obs, reward, terminated, _, info = env.step(0)  # off the grid: stays
    assert (reward, terminated, info["collision"], info["position"]) == (-1.0, False, True, (0, 0))
    assert info["turns"] == 1


def test_terminate_on_collision_ends_the_episode():
    env = CoverageEnv(map=OPEN_3X3, on_collision="terminate")
    env.reset(seed=0)
    assert env.step(2)[1:3] == (-1.0, True)


def test_cells_cut_off_from_the_start_are_not_to_be_covered():
    env = CoverageEnv(map=WALLED)
    env.reset(seed=0)
    for action in (1, 3, 0, 3, 1):
        info = env.step(action)[4]
    assert info["is_success"] and info["coverage"] == 1.0 and info["covered"] == 6


def test_both_env_checkers_pass_and_masks_follow_the_walls():
    for encoding in ("codes", "onehot"):
        env = CoverageEnv(map="m2", encoding=encoding)
        check_env(env)
        sb3_check_env(env, warn=False)
    env = CoverageEnv(map="m1")
    env.reset(seed=0)
    np.testing.assert_array_equal(env.action_masks(), [False, True, False, True])


def test_a_voxel_map_is_refused():
    with pytest.raises(ValueError, match="coverage runs on flat maps"):
        CoverageEnv(map="m1-3d")


def test_info_measures_the_distance_and_the_turning_of_a_tour():
    env = CoverageEnv(map=OPEN_3X3)
    env.reset(seed=0)
    for action in path_actions(boustrophedon_tour(env.grid)):
        info = env.step(action)[4]
    assert (info["path_length"], info["heading_change"]) == (8.0, pytest.approx(2 * np.pi))
    env.reset(seed=0)
    env.step(1)
    info = env.step(0)[4]  # a reversal turns by pi
    assert (info["turns"], info["heading_change"], info["path_length"]) == (1, pytest.approx(np.pi), 2.0)
    assert env.optimum() == {"path_length": 8, "turns": 4, "lower_bound_steps": 8, "cells": 9}
