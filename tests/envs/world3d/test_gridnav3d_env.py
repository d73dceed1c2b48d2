"""GridNav3DEnv: the six moves, the paper's rewards and collision rule in 3-D, turns, the observations, movers
and the space-time optimum, rendering, and both env checkers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs  # noqa: F401 - registers the ids
from envs import MapError
from envs.gridnav import _COLOURS, AGENT, GOAL, MOVER, OBSTACLE
from envs.planning import env_optimum, fewest_turn_shortest_path, path_actions, space_time_path
from envs.view import OFFSET_SCALE, egocentric, egocentric_nd
from envs.world3d import GridNav3DEnv
from envs.world3d.env import PATH_RGB

TWO_FLOORS = "S..\n#..\n---\n#..\n..G\n"


def test_registered_ids_load_their_voxel_maps():
    assert gym.make("GridNav3D-M1-v0").unwrapped.grid.shape == (3, 7, 7)
    assert gym.make("GridNav3D-M2-v0").unwrapped.grid.shape == (3, 5, 5)
    env = gym.make("GridNav3D-v0")
    assert env.unwrapped.grid.shape == (3, 7, 7) and env.spec.max_episode_steps == 1000
    assert gym.make("GridNav3D-v0", map="random:2x4x4:0.2:3").unwrapped.grid.shape == (2, 4, 4)


def test_a_flat_map_is_refused_by_the_3d_env():
    with pytest.raises(MapError, match="not a voxel map"):
        GridNav3DEnv(map="m1")


@pytest.mark.parametrize("spec", ["random:7x7:0.2", "random:7x7:0.2:1"])
def test_a_flat_random_spec_names_the_voxel_form(spec):
    with pytest.raises(MapError, match=f"^{spec}: a random voxel map is written random:FLOORSxHEIGHTxWIDTH:DENSITY"):
        GridNav3DEnv(map=spec)


def test_six_moves_rise_and_descend_between_floors():
    env = GridNav3DEnv(map=TWO_FLOORS)
    assert env.action_space.n == 6
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(3)  # right on floor 0
    assert (reward, terminated, info["position"]) == (0.0, False, (0, 0, 1))
    _, reward, _, _, info = env.step(4)  # rise
    assert info["position"] == (1, 0, 1) and info["turns"] == 1
    _, _, _, _, info = env.step(5)  # descend
    assert info["position"] == (0, 0, 1) and info["turns"] == 2


@pytest.mark.parametrize(("action", "position"), [(5, (0, 0, 0)), (0, (0, 0, 0))])
def test_leaving_the_world_is_a_collision_that_ends_the_episode(action, position):
    env = GridNav3DEnv(map=TWO_FLOORS)
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(action)
    assert (reward, terminated, info["collision"], info["position"]) == (-1.0, True, True, position)


def test_stay_on_collision_keeps_the_robot_in_place():
    env = GridNav3DEnv(map=TWO_FLOORS, on_collision="stay")
    env.reset(seed=0)
    env.step(3)
    env.step(4)  # rise to (1, 0, 1)
    _, reward, terminated, _, info = env.step(2)  # into the wall at (1, 0, 0)
    assert (reward, terminated, info["position"]) == (-1.0, False, (1, 0, 1))


@pytest.mark.parametrize(("env_id", "steps", "turns"), [("GridNav3D-M1-v0", 14, 4), ("GridNav3D-M2-v0", 24, 9)])
def test_the_planners_path_reaches_the_goal_with_its_turns(env_id, steps, turns):
    env = gym.make(env_id)
    env.reset(seed=0)
    actions = path_actions(fewest_turn_shortest_path(env.unwrapped.grid))
    results = [env.step(a) for a in actions]
    rewards, info = [r[1] for r in results], results[-1][4]
    assert info["is_success"] and rewards == [0.0] * (steps - 1) + [1.0]
    assert (info["steps"], info["turns"]) == (steps, turns)
    assert env_optimum(env.unwrapped) == {"path_length": steps, "turns": turns}


def test_codes_observation_is_the_voxel_grid():
    env = GridNav3DEnv(map=TWO_FLOORS)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2, 2, 3) and env.observation_space.contains(obs)
    assert obs[0, 0, 0] == AGENT and obs[1, 1, 2] == GOAL and obs[0, 1, 0] == OBSTACLE and obs[1, 0, 1] == 0.0


def test_onehot_and_heading_planes():
    env = GridNav3DEnv(map=TWO_FLOORS, encoding="onehot", observe_heading=True)
    env.reset(seed=0)
    env.step(3)
    obs, *_ = env.step(4)
    assert obs.shape == (4, 2, 2, 3)
    assert obs[0].sum() == 2 and obs[1, 1, 1, 2] == 1.0 and obs[2, 1, 0, 1] == 1.0 and obs[2].sum() == 1
    assert obs[3, 1, 0, 1] == pytest.approx(5 / 6) and obs[3].sum() == pytest.approx(5 / 6)  # heading: (action + 1) / 6


def test_egocentric_cube_and_the_goals_three_offsets():
    env = GridNav3DEnv(map="m1-3d", view={"radius": 1})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 3, 3, 3) and env.observation_space.contains(obs)
    assert obs[0, 1, 1, 1] == AGENT
    assert (obs[0, 0] == OBSTACLE).all()  # the floor below floor 0 is outside: it reads as obstacles
    assert [obs[1 + axis, 0, 0, 0] for axis in range(3)] == pytest.approx([2 / OFFSET_SCALE, 6 / OFFSET_SCALE,
                                                                           6 / OFFSET_SCALE])


def test_egocentric_nd_equals_the_flat_window_on_flat_planes():
    rng = np.random.default_rng(0)
    planes, pad = rng.random((3, 6, 7)).astype(np.float32), np.array([1.0, 0.0, 0.5], dtype=np.float32)
    for cell in [(0, 0), (5, 6), (2, 3)]:
        assert np.array_equal(egocentric_nd(planes, pad, cell, (4, 1), 2), egocentric(planes, pad, cell, (4, 1), 2))


@pytest.mark.parametrize("env_id", ["GridNav3D-M1-v0", "GridNav3D-M2-v0"])
def test_the_space_time_path_dodges_the_patrols_of_the_map_file(env_id):
    env = gym.make(env_id, n_movers=2)
    env.reset(seed=0)
    optimum = env_optimum(env.unwrapped)
    assert optimum["lower_bound"] is False and optimum["path_length"] > fewest_turn_shortest_path(
        env.unwrapped.grid).__len__() - 1
    path = space_time_path(env.unwrapped.grid, env.unwrapped.mover_schedule)
    for action in path_actions(path):
        obs, reward, terminated, _, info = env.step(action)
        assert not info["collision"]
        assert (obs == MOVER).sum() == 2
    assert (reward, terminated, info["steps"]) == (1.0, True, optimum["path_length"])


def test_a_mover_moving_into_the_robots_cell_is_a_collision_and_passing_beside_it_is_not():
    text = "; patrol: 0,0,2 1,0,2\nS..\n...\n---\n...\n..G\n"  # a mover rising and falling in the column (0, 2)
    env = GridNav3DEnv(map=text, n_movers=1)
    env.reset(seed=0)
    assert env.movers.cells == [(0, 0, 2)]
    _, reward, _, _, info = env.step(3)  # to (0, 0, 1); the mover rises to (1, 0, 2)
    assert not info["collision"] and info["movers"] == [(1, 0, 2)]
    _, reward, terminated, _, info = env.step(4)  # rise to (1, 0, 1): the mover comes down to (0, 0, 2)
    assert not info["collision"]
    _, reward, terminated, _, info = env.step(5)  # descend to (0, 0, 1) as the mover rises: safe
    assert (reward, info["collision"], info["movers"]) == (0.0, False, [(1, 0, 2)])
    env.reset(seed=0)
    env.step(3)
    _, reward, terminated, _, info = env.step(3)  # into (0, 0, 2) while the mover comes back down into it
    assert (reward, terminated, info["collision"]) == (-1.0, True, True)


def test_random_movers_stay_on_free_cells_off_the_goal():
    env = GridNav3DEnv(map="m1-3d", n_movers=4, mover_rule="random", on_collision="stay")
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(60):
        info = env.step(int(rng.integers(6)))[4]
        for cell in info["movers"]:
            assert env.grid.is_free(cell) and cell != env.grid.goal
        assert len(set(info["movers"])) == 4


def test_a_random_world_is_drawn_at_each_reset():
    env = GridNav3DEnv(map="random:3x5x5:0.3")
    env.reset(seed=0)
    first = env.grid.obstacles.copy()
    env.reset(seed=1)
    assert env.grid.shape == (3, 5, 5) and not np.array_equal(first, env.grid.obstacles)


def test_rgb_array_shows_the_floors_side_by_side_with_the_path():
    env = GridNav3DEnv(map="m1-3d", render_mode="rgb_array", cell_pixels=4)
    env.reset(seed=0)
    for action in (1, 1, 1):
        env.step(action)
    image = env.render()
    assert image.shape == (7 * 4, (3 * 7 + 2) * 4, 3) and image.dtype == np.uint8

    def pixel(floor: int, row: int, col: int) -> tuple[int, ...]:
        return tuple(image[row * 4 + 2, (floor * 8 + col) * 4 + 2])

    assert pixel(0, 3, 0) == _COLOURS["agent"] and pixel(0, 1, 0) == PATH_RGB
    assert pixel(2, 6, 6) == _COLOURS["goal"] and pixel(1, 0, 0) == _COLOURS["obstacle"]


def test_ansi_shows_the_floors_side_by_side():
    env = GridNav3DEnv(map=TWO_FLOORS, render_mode="ansi")
    env.reset(seed=0)
    assert env.render() == "A..  #..\n#..  ..G\n"


@pytest.mark.parametrize("kwargs", [{}, {"encoding": "onehot", "n_movers": 2}, {"view": {"radius": 2}},
                                    {"n_movers": 3, "mover_rule": "random", "encoding": "binary"}])
def test_both_env_checkers_pass(kwargs):
    env = GridNav3DEnv(map="m2-3d", **kwargs)
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)


def test_action_masks_allow_the_free_moves():
    env = GridNav3DEnv(map=TWO_FLOORS)
    env.reset(seed=0)
    assert env.action_masks().tolist() == [False, False, False, True, False, False]
