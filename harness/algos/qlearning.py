"""Tabular Q-learning by the paper's Eq. 1, the paper's "existing method" comparator.

Q_new(s, a) = (1 - alpha) Q_old(s, a) + alpha (r + gamma max_a' Q(s', a')), with no bootstrap from a terminal
state. The state is the robot's cell (and heading, when the env observes it), which on a static map is all the
observation holds. With action masking, exploration and the greedy choice only take moves into free cells.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

from harness.config import ExperimentConfig
from harness.greedy import GreedyEvaluator
from harness.interrupt import stop_requested
from harness.recorder import EpisodeRecorder, FunctionLearner, Learner
from harness.schedules import EpisodeSchedule


def run(config: ExperimentConfig, env: gym.Env, evaluator: GreedyEvaluator,
        record: Callable[[Learner], EpisodeRecorder], run_dir: Path) -> int:
    """Train a Q-table until the recorder stops it; save ``qtable.npy``; return the table's size.

    Its ``train/loss`` is the mean squared TD error (target - Q(s, a))^2 of the episode's updates, the quantity
    DQN's MSE loss averages over a batch; ``train/learning_rate`` is alpha.
    """
    params = config.qlearning
    table = np.full((len(evaluator.states), 4), params.initial_q, dtype=np.float64)
    masked = config.aids.action_masking
    free = ~evaluator.blocked
    allowed = free if masked else np.ones_like(free)
    schedule = EpisodeSchedule(config.exploration)
    rng = np.random.default_rng(config.seed)
    stats = {"train/learning_rate": params.alpha}
    recorder = record(FunctionLearner(q_values=lambda: table, epsilon=lambda: schedule.value,
                                      train_stats=lambda: stats, blocked=evaluator.blocked if masked else None))
    timesteps, first = 0, True
    while True:
        _, info = env.reset(seed=config.seed if first else None)
        first, state, reward_sum, done = False, evaluator.state_of(info["position"]), 0.0, False
        squared_td, updates = 0.0, 0
        while not done:
            moves = np.flatnonzero(allowed[state])
            if rng.random() < schedule.value:
                action = int(rng.choice(moves))
            else:
                action = int(moves[table[state, moves].argmax()])
            _, reward, terminated, truncated, info = env.step(action)
            timesteps += 1
            schedule.step()
            nxt = evaluator.state_of(info["position"], info["heading"])
            best = table[nxt, free[nxt]].max() if config.aids.mask_target else table[nxt].max()
            target = reward if terminated else reward + params.gamma * best
            squared_td, updates = squared_td + (target - table[state, action]) ** 2, updates + 1
            table[state, action] = (1 - params.alpha) * table[state, action] + params.alpha * target
            reward_sum += float(info.get("paper_reward", reward))
            state, done = nxt, terminated or truncated
            if stop_requested():  # SIGINT: end after this step
                break
        stats["train/loss"] = squared_td / updates
        if not done:  # stopped mid-episode: the unfinished episode is not recorded
            break
        stop = recorder.end_episode(timesteps=timesteps, steps=info["steps"], reward=reward_sum,
                                    success=info["is_success"], collision=info["collision"], turns=info["turns"])
        schedule.advance()
        if stop or stop_requested():
            break
    np.save(run_dir / "qtable.npy", table)
    return int(table.size)
