"""Moving obstacles and unseen maps: the moving obstacles' rules, their collisions, masks, seeding, and the checkers on
the new ids."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs  # noqa: F401 - registers the ids
from envs import GridNavEnv, MapError
from envs.movers import Patrol
from harness.learners.masking import action_masks

#: Two rows; the mover patrols row 0 from column 3 to column 1 and back (cells (0,3), (0,2), (0,1)).
SWAP_MAP = "; patrol: 0,3 0,1\nS....\n....G\n"
#: The mover alternates between (0,2) and (0,1), the cell the robot enters first.
INTO_ROBOT_MAP = "; patrol: 0,2 0,1\nS....\n....G\n"


def test_patrol_reverses_at_its_ends():
    patrol = Patrol(((4, 5), (4, 4), (4, 3)))
    assert patrol.period == 4
    assert [patrol.at(t) for t in range(9)] == [(4, 5), (4, 4), (4, 3), (4, 4), (4, 5), (4, 4), (4, 3), (4, 4),
                                                (4, 5)]


def test_dynamic_m1_patrol_follows_its_map_line_and_reverses():
    env = gym.make("GridNav-Dynamic-M1-v0", on_collision="stay").unwrapped
    _, info = env.reset(seed=0)
    seen = [info["movers"][0]]
    for _ in range(9):
        _, _, _, _, info = env.step(2)  # left from the start: a wall, the robot stays
        seen.append(info["movers"][0])
    # ; patrol: 4,5 4,1 -> (4,5) .. (4,1), back to (4,5), then towards (4,1) again
    assert seen == [(4, 5), (4, 4), (4, 3), (4, 2), (4, 1), (4, 2), (4, 3), (4, 4), (4, 5), (4, 4)]
    assert info["movers"][1] == (8, 3)  # mover 2: 8,4 -> 8,2 and back, period 4, at t = 9


def test_random_mover_never_enters_the_goal_a_wall_another_mover_or_the_robot():
    env = GridNavEnv(map="S..#\n....\n.#..\n...G\n", n_movers=3, mover_rule="random", on_collision="stay")
    env.reset(seed=7)
    rng = np.random.default_rng(0)
    visited = set()
    for _ in range(3000):
        _, _, _, _, info = env.step(int(rng.integers(4)))
        movers = info["movers"]
        assert len(set(movers)) == 3
        for cell in movers:
            assert env.grid.is_free(cell) and cell != env.grid.goal and cell != info["position"]
        visited |= set(movers)
    assert visited == set(env.grid.free_cells()) - {env.grid.goal}  # they do move: every other free cell


def test_swap_with_a_mover_is_a_collision_with_minus_one():
    env = GridNavEnv(map=SWAP_MAP, n_movers=1)
    _, info = env.reset(seed=0)
    assert info["movers"] == [(0, 3)]
    _, reward, terminated, _, info = env.step(3)  # robot (0,1), mover (0,2)
    assert (reward, terminated, info["movers"]) == (0.0, False, [(0, 2)])
    _, reward, terminated, _, info = env.step(3)  # robot -> (0,2) while the mover -> (0,1): they swap
    assert (reward, terminated, info["collision"]) == (-1.0, True, True)
    assert info["position"] == (0, 1) and info["movers"] == [(0, 1)]


def test_a_mover_moving_into_the_robot_is_a_collision_and_stay_keeps_the_episode():
    env = GridNavEnv(map=INTO_ROBOT_MAP, n_movers=1, on_collision="stay")
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(3)  # robot -> (0,1), the mover (0,2) -> (0,1)
    assert (reward, terminated, info["collision"], info["position"]) == (-1.0, False, True, (0, 0))
    terminating = GridNavEnv(map=INTO_ROBOT_MAP, n_movers=1)
    terminating.reset(seed=0)
    assert terminating.step(3)[1:3] == (-1.0, True)


def test_moving_behind_a_mover_that_leaves_is_no_collision():
    env = GridNavEnv(map=SWAP_MAP, n_movers=1)
    env.reset(seed=0)
    env.step(1)  # down to (1,0); mover (0,2)
    env.step(3)  # (1,1); mover (0,1)
    _, reward, terminated, _, info = env.step(3)  # (1,2); mover (0,2): below it, not into it
    assert (reward, terminated, info["collision"]) == (0.0, False, False)


@pytest.mark.parametrize("encoding", ["codes", "binary", "onehot"])
def test_masks_refuse_a_move_into_a_mover_and_match_the_observation_masks(encoding):
    env = GridNavEnv(map=SWAP_MAP, n_movers=1, encoding=encoding)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(3)  # robot (0,1), mover (0,2): right is masked
    np.testing.assert_array_equal(env.action_masks(), [False, True, True, False])
    from_obs = action_masks(torch.as_tensor(obs[None]), encoding, movers=True).numpy()[0]
    np.testing.assert_array_equal(from_obs, env.action_masks())
    # without movers in view, the mask from the observation would allow the move into the mover
    assert action_masks(torch.as_tensor(obs[None]), encoding).numpy()[0][3]


def test_masks_fall_back_to_the_walls_when_movers_hold_every_free_neighbour():
    # The robot's only free neighbour is (0,1), where the mover stands at t = 0.
    env = GridNavEnv(map="; patrol: 0,1 0,2\nS..\n#.G\n", n_movers=1)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.action_masks(), [False, False, False, True])
    np.testing.assert_array_equal(action_masks(torch.as_tensor(obs[None]), "codes", movers=True).numpy()[0],
                                  [False, False, False, True])


def test_movers_have_their_own_code_and_onehot_plane():
    codes = GridNavEnv(map=SWAP_MAP, n_movers=1)
    obs, _ = codes.reset(seed=0)
    assert obs[0, 3] == -0.5 and obs[0, 0] == 1.0
    onehot = GridNavEnv(map=SWAP_MAP, n_movers=1, encoding="onehot")
    obs, _ = onehot.reset(seed=0)
    assert obs.shape == (4, 2, 5) and obs[3].sum() == 1.0 and obs[3, 0, 3] == 1.0
    assert GridNavEnv(map=SWAP_MAP, encoding="onehot").observation_space.shape == (3, 2, 5)  # unchanged


def test_render_draws_the_movers():
    env = GridNavEnv(map=SWAP_MAP, n_movers=1, render_mode="ansi")
    env.reset(seed=0)
    assert env.render() == "A..M.\n....G\n"
    rgb = GridNavEnv(map=SWAP_MAP, n_movers=1, render_mode="rgb_array", cell_pixels=4)
    rgb.reset(seed=0)
    assert tuple(rgb.render()[2, 3 * 4 + 2]) == (230, 120, 20)


@pytest.mark.parametrize("rule", ["patrol", "random"])
def test_a_seed_reproduces_a_whole_episode_movers_included(rule):
    def episode(seed: int) -> list:
        env = gym.make("GridNav-Dynamic-v0", map="m2", mover_rule=rule, on_collision="stay")
        _, info = env.reset(seed=seed)
        rng = np.random.default_rng(1)
        out = [info["movers"]]
        for _ in range(200):
            out.append(env.step(int(rng.integers(4)))[4]["movers"])
        return out

    assert episode(3) == episode(3)
    assert episode(3) != episode(4)


def test_patrols_chosen_at_reset_avoid_start_goal_and_each_other():
    env = GridNavEnv(map="m1", n_movers=4)
    for seed in range(20):
        env.reset(seed=seed)
        cells = [c for p in env.movers.patrols for c in p.cells]
        assert len(cells) == len(set(cells)) and env.grid.start not in cells and env.grid.goal not in cells
        assert all(2 <= len(p.cells) <= 5 for p in env.movers.patrols)
    assert env.mover_schedule is None  # they change from episode to episode


def test_a_bad_patrol_line_names_the_map_and_line():
    with pytest.raises(MapError, match=r"line 1: the patrol .* crosses \(0, 0\)"):
        GridNavEnv(map="; patrol: 0,0 0,2\nS...\n...G\n", n_movers=1)
    with pytest.raises(MapError, match="line 1: a patrol line reads"):
        GridNavEnv(map="; patrol: 0,1\nS...\n...G\n", n_movers=1)
    with pytest.raises(ValueError, match=r"^mover_rule must be one of"):
        GridNavEnv(map="m1", n_movers=1, mover_rule="teleport")


@pytest.mark.parametrize("env_id, kwargs", [
    ("GridNav-Dynamic-M1-v0", {}),
    ("GridNav-Dynamic-M2-v0", {"encoding": "onehot", "observe_heading": True}),
    ("GridNav-Dynamic-M1-v0", {"mover_rule": "random", "encoding": "binary"}),
    ("GridNav-Dynamic-v0", {"map": "m2"}),
    ("GridNav-Dynamic-v0", {"map": "random:9x9:0.25", "view": {"radius": 2}}),
    ("GridNav-M2-v0", {"view": {"radius": 3}, "encoding": "onehot"}),
])
def test_new_variants_pass_both_env_checkers(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SB3 suggests images or flat vectors; a grid is neither
        sb3_check_env(env.unwrapped)
