"""The masks the learners read off observations, and the greedy evaluator, on voxel maps (six moves)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.planning import fewest_turn_shortest_path, path_actions, space_time_path
from envs.world3d import GridNav3DEnv
from harness.core.greedy import GreedyEvaluator
from harness.learners.masking import _masks, _masks_nd, action_masks


@pytest.mark.parametrize("kwargs", [{}, {"encoding": "binary"}, {"encoding": "onehot"}, {"observe_heading": True},
                                    {"view": {"radius": 1}}, {"encoding": "onehot", "n_movers": 2},
                                    {"n_movers": 2, "view": {"radius": 2}}])
def test_masks_from_voxel_observations_equal_the_envs(kwargs):
    env = GridNav3DEnv(map="m1-3d", on_collision="stay", **kwargs)
    movers = env.n_movers > 0
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs = env._observe()
        from_obs = action_masks(torch.as_tensor(obs[None]), env.encoding, movers, axes=3).numpy()[0]
        np.testing.assert_array_equal(from_obs, env.action_masks())
        env.step(int(rng.choice(np.flatnonzero(env.action_masks()))))


def test_the_nd_masks_equal_the_flat_ones_on_flat_planes():
    rng = np.random.default_rng(1)
    obstacles = torch.as_tensor(rng.random((8, 5, 6)) < 0.4)
    agent = torch.zeros((8, 5, 6), dtype=torch.bool)
    agent[torch.arange(8), torch.as_tensor(rng.integers(5, size=8)), torch.as_tensor(rng.integers(6, size=8))] = True
    assert torch.equal(_masks_nd(agent, obstacles), _masks(agent, obstacles))


@pytest.mark.parametrize("observe_heading", [False, True])
def test_greedy_evaluator_follows_the_planners_actions_on_a_voxel_map(observe_heading):
    env = GridNav3DEnv(map="m2-3d", observe_heading=observe_heading)
    evaluator = GreedyEvaluator(env)
    per_cell = 7 if observe_heading else 1  # headings: none, and the six moves
    assert len(evaluator.states) == len(env.grid.free_cells()) * per_cell == 31 * per_cell
    assert evaluator.blocked.shape == (len(evaluator.states), 6)
    path = fewest_turn_shortest_path(env.grid)
    actions = np.zeros(len(evaluator.states), dtype=np.int64)
    heading = None
    for cell, action in zip(path, path_actions(path), strict=False):
        actions[evaluator.state_of(cell, heading)] = action
        heading = action
    result = evaluator.rollout(actions)
    assert (result.outcome, result.steps, result.turns) == ("goal", 24, 9)


def test_greedy_evaluator_with_the_movers_follows_the_space_time_path():
    env = GridNav3DEnv(map="m1-3d", n_movers=2)
    evaluator = GreedyEvaluator(env)
    path = space_time_path(env.grid, env.mover_schedule)
    actions = np.zeros(len(evaluator.states), dtype=np.int64)
    for t, (cell, action) in enumerate(zip(path, path_actions(path), strict=False)):
        actions[evaluator.state_of(cell, None, t % len(env.mover_schedule))] = action
    result = evaluator.rollout(actions)
    assert (result.outcome, result.steps) == ("goal", 22)
