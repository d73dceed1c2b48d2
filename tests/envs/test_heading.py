"""Turn-aware learning: the env's turn and step penalties, the heading channel of the observation, and
the greedy evaluator and Q-network over (cell, heading) states."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from torch import nn

import envs  # noqa: F401 - registers the GridNav environments
from envs import GridNavEnv
from envs.gridnav import NO_HEADING
from harness.config.loader import validate
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.schedules import EpisodeSchedule
from harness.learners.dqn import build_model, param_count

UP, DOWN, LEFT, RIGHT = range(4)
#: 3x3, no obstacles, G two cells right of S.
OPEN_MAP = "S.G\n...\n..."


def test_turn_penalty_is_paid_on_a_turning_move_only():
    env = GridNavEnv(map="m1", turn_penalty=0.05)
    env.reset()
    rewards = [env.step(action)[1] for action in (RIGHT, RIGHT, RIGHT, RIGHT, DOWN, DOWN)]  # S -> (0, 4) -> (2, 4)
    assert rewards == [0.0, 0.0, 0.0, 0.0, -0.05, 0.0]  # the first move has no heading to turn from
    _, reward, terminated, _, info = env.step(LEFT)  # into the block at (2, 3): a collision, not a turn
    assert (reward, terminated, info["collision"], info["turns"]) == (-1.0, True, True, 1)


def test_turn_penalty_is_paid_on_the_move_into_the_goal_too():
    env = GridNavEnv(map="S.\n.G", turn_penalty=0.05)
    env.reset()
    assert env.step(RIGHT)[1] == 0.0
    _, reward, terminated, _, info = env.step(DOWN)
    assert (reward, terminated, info["is_success"], info["turns"]) == (pytest.approx(0.95), True, True, 1)


def test_step_penalty_is_paid_on_every_step_but_the_goal():
    env = GridNavEnv(map="S.G", step_penalty=0.01)
    env.reset()
    assert env.step(UP)[1] == pytest.approx(-1.01)  # a collision is a step that does not reach G
    env.reset()
    assert [env.step(RIGHT)[1] for _ in range(2)] == [pytest.approx(-0.01), 1.0]


def test_default_env_pays_the_paper_reward_only():
    env = GridNavEnv(map="S.\n.G")
    env.reset()
    assert [env.step(a)[1] for a in (RIGHT, DOWN)] == [0.0, 1.0]


@pytest.mark.parametrize(("option", "value"), [("turn_penalty", -0.1), ("step_penalty", -0.01)])
def test_negative_penalties_are_refused(option, value):
    with pytest.raises(ValueError, match="must be >= 0"):
        GridNavEnv(map="m1", **{option: value})


def test_heading_observation_has_a_second_channel_with_the_heading_at_the_agent():
    env = GridNavEnv(map="m1", observe_heading=True)
    plain = GridNavEnv(map="m1")
    assert env.observation_space.shape == (2, 9, 9)
    obs, info = env.reset()
    assert obs.shape == (2, 9, 9) and obs.dtype == np.float32 and info["heading"] == NO_HEADING
    np.testing.assert_array_equal(obs[0], plain.reset()[0])
    assert not obs[1].any()  # before the first move: 0 at the agent's cell too
    expected = {UP: 0.25, DOWN: 0.5, LEFT: 0.75, RIGHT: 1.0}  # (heading + 1) / 4
    for action, cell in ((RIGHT, (0, 1)), (DOWN, (1, 0)), (LEFT, (0, 0)), (UP, (0, 0))):
        env.reset()
        if cell == (0, 0):  # come back to S with the move under test
            env.step(DOWN if action == UP else RIGHT)
        obs, _, _, _, info = env.step(action)
        assert info["position"] == cell and info["heading"] == action
        assert obs[1][cell] == expected[action]
        assert np.count_nonzero(obs[1]) == 1
        np.testing.assert_array_equal(obs[0], plain.observation_at(cell))


def test_a_collision_keeps_the_heading_of_the_last_move():
    env = GridNavEnv(map="m1", observe_heading=True, on_collision="stay")
    env.reset()
    env.step(RIGHT)
    obs, reward, terminated, _, info = env.step(DOWN)  # (1, 1) is an obstacle
    assert (reward, terminated, info["position"], info["heading"]) == (-1.0, False, (0, 1), RIGHT)
    assert obs[1][0, 1] == 1.0


def test_heading_is_in_info_without_observe_heading_too():
    env = gymnasium.make("GridNav-M1-v0")
    _, info = env.reset(seed=0)
    assert info["heading"] == NO_HEADING
    _, _, _, _, info = env.step(DOWN)
    assert info["heading"] == DOWN and env.observation_space.shape == (9, 9)


def test_observation_at_matches_what_step_returns_with_heading():
    env = GridNavEnv(map="m2", observe_heading=True)
    env.reset()
    for action in (RIGHT, RIGHT, RIGHT, DOWN, DOWN):
        obs, _, _, _, info = env.step(action)
        np.testing.assert_array_equal(obs, env.observation_at(info["position"], info["heading"]))


def test_greedy_evaluator_with_heading_has_five_states_per_free_cell():
    evaluator = GreedyEvaluator(GridNavEnv(map="m2", observe_heading=True))
    plain = GreedyEvaluator(GridNavEnv(map="m2"))
    assert len(plain.states) == 48 and len(evaluator.states) == 5 * 48 == 240
    assert evaluator.observations.shape == (240, 2, 11, 11)
    assert evaluator.states[:5] == [((0, 0), None), ((0, 0), UP), ((0, 0), DOWN), ((0, 0), LEFT), ((0, 0), RIGHT)]
    assert evaluator.state_of((0, 1), RIGHT) == 9 and evaluator.state_of((0, 1)) == 5
    # The blocked moves of a cell do not depend on the heading.
    np.testing.assert_array_equal(evaluator.blocked, np.repeat(plain.blocked, 5, axis=0))


def test_greedy_rollout_with_heading_follows_the_heading_of_each_state():
    """A policy no cell-only table can hold: at (0, 1) it goes left when heading up and right when heading right.
    S -down-> (1, 0) -right-> (1, 1) -up-> (0, 1) -left-> S -right-> (0, 1) -right-> G."""
    env = GridNavEnv(map=OPEN_MAP, observe_heading=True)
    evaluator = GreedyEvaluator(env)
    actions = np.full(len(evaluator.states), UP)  # anything else walks off the top
    for cell, heading, action in (((0, 0), None, DOWN), ((1, 0), DOWN, RIGHT), ((1, 1), RIGHT, UP),
                                  ((0, 1), UP, LEFT), ((0, 0), LEFT, RIGHT), ((0, 1), RIGHT, RIGHT)):
        actions[evaluator.state_of(cell, heading)] = action
    path = evaluator.rollout(actions)
    assert path.path == [(0, 0), (1, 0), (1, 1), (0, 1), (0, 0), (0, 1), (0, 2)]
    assert (path.outcome, path.steps, path.turns) == ("goal", 6, 4)
    # Left again at (0, 1) heading right comes back to (S, heading left): a repeated state, a loop.
    actions[evaluator.state_of((0, 1), RIGHT)] = LEFT
    assert evaluator.rollout(actions).outcome == "loop"
    actions[evaluator.state_of((0, 1), RIGHT)] = UP
    crash = evaluator.rollout(actions)
    assert (crash.outcome, crash.steps) == ("collision", 6)


def test_m2_network_with_heading_flattens_242_inputs():
    config = validate({"name": "h", "env": {"id": "GridNav-M2-v0", "kwargs": {"observe_heading": True}},
                       "dqn": {"buffer_size": 100}}, "test")
    model = build_model(config, make_env(config), EpisodeSchedule(config.exploration))
    linear = [m for m in model.q_net.modules() if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(242, 128), (128, 128), (128, 4)]
    assert param_count(model) == (2 * 121) * 128 + 128 + 128 * 128 + 128 + 128 * 4 + 4 == 48132
