"""The choices the paper leaves unstated (section 2): each config option's effect on the environment or
the learner, with real values. See README, "The paper's unstated choices"."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from stable_baselines3.common.logger import Logger
from torch import nn

import envs  # noqa: F401 - registers the GridNav ids
from envs.gridnav import ENCODINGS
from harness.config.loader import apply_overrides, validate
from harness.config.schema import ExperimentConfig
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.schedules import EpisodeSchedule, epsilon_after
from harness.learners.dqn import PaperDQN, build_model
from harness.learners.masking import action_masks
from harness.run.train import train


def config(overrides: dict[str, Any] | None = None) -> ExperimentConfig:
    """A tiny DQN run on M1 (a few episodes, a small buffer)."""
    data = {"name": "choices", "budget": {"episodes": 6, "timesteps": 5000},
            "dqn": {"buffer_size": 500, "learning_starts": 16, "batch_size": 8}}
    return validate(apply_overrides(data, overrides or {}), "test")


def model(overrides: dict[str, Any] | None = None) -> PaperDQN:
    cfg = config(overrides)
    return build_model(cfg, make_env(cfg), EpisodeSchedule(cfg.exploration))


# --- the observation encoding --------------------------------------------------------------------------


def test_binary_encoding_is_free_one_obstacle_zero_agent_half():
    env = gym.make("GridNav-M1-v0", encoding="binary").unwrapped
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9, 9) and env.observation_space.low.min() == 0.0
    assert obs[0, 0] == 0.5  # the agent at S
    assert set(np.unique(obs[env.grid.obstacles])) == {0.0}
    free = ~env.grid.obstacles
    free[0, 0] = False
    assert set(np.unique(obs[free])) == {1.0}  # the goal is not marked


def test_onehot_encoding_has_obstacle_goal_and_agent_planes():
    env = gym.make("GridNav-M2-v0", encoding="onehot").unwrapped
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 11, 11)
    np.testing.assert_array_equal(obs[0], env.grid.obstacles.astype(np.float32))
    assert obs[1].sum() == 1 and obs[1][env.grid.goal] == 1
    assert obs[2].sum() == 1 and obs[2][0, 0] == 1
    obs, *_ = env.step(3 if env.grid.is_free((0, 1)) else 1)
    assert obs[2].sum() == 1 and obs[2][0, 0] == 0


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("heading", [False, True])
def test_masks_read_off_every_encoding_equal_the_env_masks(encoding: str, heading: bool):
    env = gym.make("GridNav-M2-v0", encoding=encoding, observe_heading=heading).unwrapped
    evaluator = GreedyEvaluator(env)
    masks = action_masks(torch.as_tensor(evaluator.observations), encoding).numpy()
    np.testing.assert_array_equal(masks, ~evaluator.blocked)


def test_onehot_network_takes_three_planes():
    net = model({"env.kwargs.encoding": "onehot"}).q_net
    first = next(m for m in net.modules() if isinstance(m, nn.Linear))
    assert first.in_features == 3 * 81


# --- episode length, exploration decay -------------------------------------------------------------------


def test_max_episode_steps_truncates_episodes():
    cfg = config({"env.max_episode_steps": 7, "env.kwargs.on_collision": "stay"})
    env = make_env(cfg)
    env.reset(seed=0)
    for step in range(1, 8):
        _, _, terminated, truncated, _ = env.step(0)  # up from the top row: a collision every step, staying put
        assert not terminated
        assert truncated == (step == 7)


def test_per_step_decay_moves_epsilon_every_step():
    cfg = config({"exploration.decay_per": "step", "exploration.decay": 0.999}).exploration
    schedule = EpisodeSchedule(cfg)
    for _ in range(250):
        schedule.step()
    schedule.advance()  # an episode end does not move a per-step schedule
    assert schedule.value == pytest.approx(0.9 * 0.999**250)
    linear = config({"exploration.decay_per": "step", "exploration.schedule": "linear",
                     "exploration.decay_steps": 100}).exploration
    assert epsilon_after(linear, 50) == pytest.approx((0.9 + 0.01) / 2)


def test_per_step_decay_reaches_the_run_epsilon_column(tmp_path):
    result = train(config({"exploration.decay_per": "step", "exploration.decay": 0.99}), out=tmp_path / "run")
    rows = pd.read_csv(tmp_path / "run" / "episodes.csv")
    expected = [max(0.01, 0.9 * 0.99**t) for t in rows["timesteps"]]
    np.testing.assert_allclose(rows["epsilon"], expected)
    assert result.summary["episodes"] == 6


# --- the learner -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(("unit", "updates"), [("episode", 20), ("step", 400)])
def test_train_freq_unit_counts_updates_per_episode_or_per_step(unit: str, updates: int):
    # Episodes of exactly 20 steps (collisions keep the robot in place; the goal is never reached this fast).
    cfg = config({"dqn.train_freq_unit": unit, "dqn.learning_starts": 0, "env.max_episode_steps": 20,
                  "env.kwargs.on_collision": "stay", "exploration.initial": 0.0, "exploration.final": 0.0})
    learner = build_model(cfg, make_env(cfg), EpisodeSchedule(cfg.exploration))
    learner.set_logger(Logger(folder=None, output_formats=[]))
    learner.learn(total_timesteps=400)
    assert learner.num_timesteps == 400 and learner._episode_num == 20
    assert learner._n_updates == updates


def test_adam_epsilon_reaches_the_optimizer():
    assert model({"dqn.adam_eps": 1e-7}).policy.optimizer.param_groups[0]["eps"] == 1e-7
    assert model().policy.optimizer.param_groups[0]["eps"] == 1e-8


def test_glorot_init_gives_keras_weights_and_zero_biases():
    net = model({"policy.init": "glorot_uniform"})
    layers = [m for m in net.q_net.modules() if isinstance(m, nn.Linear)]
    for layer in layers:
        bound = math.sqrt(6 / (layer.in_features + layer.out_features))
        assert float(layer.weight.detach().abs().max()) <= bound
        assert float(layer.bias.detach().abs().max()) == 0.0
    # PyTorch's default bound is 1/sqrt(fan_in) = 0.111 for 81 inputs; Glorot's is 0.165, so it shows.
    assert float(layers[0].weight.detach().abs().max()) > 1 / math.sqrt(81)
    for online, target in zip(net.q_net.parameters(), net.q_net_target.parameters(), strict=True):
        assert torch.equal(online, target)
    default = [m for m in model().q_net.modules() if isinstance(m, nn.Linear)]
    assert float(default[0].bias.detach().abs().max()) > 0


def test_unstated_choices_validate():
    with pytest.raises(Exception, match="decay_per"):
        config({"exploration.decay_per": "minute"})
    with pytest.raises(Exception, match="init"):
        config({"policy.init": "he"})
    with pytest.raises(Exception, match="train_freq_unit"):
        config({"dqn.train_freq_unit": "hour"})
    with pytest.raises(Exception, match="max_episode_steps"):
        config({"env.max_episode_steps": 0})
