"""Tabular Q-learning by the paper's Eq. 1, the paper's "existing method" comparator.

Q_new(s, a) = (1 - alpha) Q_old(s, a) + alpha (r + gamma max_a' Q(s', a')), with no bootstrap from a terminal
state. The state is the robot's cell (and heading, when the env observes it), which on a static map is all the
observation holds; with movers that repeat every episode (patrols from the map file), also their phase
(``info["phase"]``), so the table holds the movers too. With action masking, exploration and the greedy choice
only take moves into free cells. The greedy move among equal Q-values is drawn at random
(``qlearning.tie_break: random``) or is the first in action order (``first``). In training each tie is drawn
afresh from the run's generator; the greedy evaluation after each episode ranks tied moves by keys drawn once
from a generator of its own (`tie_keys`), so evaluating does not move training's random stream and the greedy
policy of a table is one deterministic policy, which ``harness play`` rebuilds from the saved table and the seed.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

from harness.config.schema import ExperimentConfig
from harness.core.checkpoint import restore_into, restore_rng
from harness.core.greedy import GreedyEvaluator
from harness.core.interrupt import stop_requested
from harness.core.recorder import EpisodeRecorder, FunctionLearner, Learner
from harness.core.schedules import EpisodeSchedule


def tie_keys(seed: int | None, states: int, actions: int = 4) -> np.ndarray:
    """Uniform random keys, shape (states, actions), that rank a state's tied moves in the greedy evaluation of a run
    of ``seed`` (`harness.core.recorder.argmax_actions`); a stream apart from training's (spawn key 1)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,))).random((states, actions))


def td_target(reward: float, next_max: float, terminated: bool, gamma: float) -> float:
    """Eq. 1's new information r_t + gamma max_a Q(s_{t+1}, a); just r_t when s_{t+1} is terminal (the goal or,
    with ``on_collision: terminate``, a collision). A time limit is not terminal: it bootstraps."""
    return reward if terminated else reward + gamma * next_max


def eq1(q_old: float, target: float, alpha: float) -> float:
    """Eq. 1: Q_new(s_t, a_t) = (1 - alpha) Q_old(s_t, a_t) + alpha target, target from `td_target`."""
    return (1 - alpha) * q_old + alpha * target


def greedy_move(values: np.ndarray, moves: np.ndarray, tie_rng: np.random.Generator | None) -> int:
    """The move of ``moves`` with the largest of ``values`` (one state's Q-values, indexed by action); among
    equal values the first in action order, or with ``tie_rng`` one drawn uniformly (a draw only on a tie)."""
    allowed = values[moves]
    best = np.flatnonzero(allowed == allowed.max())
    if tie_rng is None or len(best) == 1:
        return int(moves[best[0]])
    return int(moves[best[tie_rng.integers(len(best))]])


def run(config: ExperimentConfig, env: gym.Env, evaluator: GreedyEvaluator,
        record: Callable[[Learner], EpisodeRecorder], run_dir: Path) -> int:
    """Train a Q-table until the recorder stops it; save ``qtable.npy``; return the table's size.

    Its ``train/loss`` is the mean squared TD error (target - Q(s, a))^2 of the episode's updates, the quantity
    DQN's MSE loss averages over a batch; ``train/learning_rate`` is alpha.
    """
    params = config.qlearning
    table = np.full(evaluator.blocked.shape, params.initial_q, dtype=np.float64)  # (states, actions)
    masked = config.aids.action_masking
    free = ~evaluator.blocked
    allowed = free if masked else np.ones_like(free)
    schedule = EpisodeSchedule(config.exploration)
    rng = np.random.default_rng(config.seed)
    at_random = params.tie_break == "random"
    keys = tie_keys(config.seed, *evaluator.blocked.shape) if at_random else None
    stats = {"train/learning_rate": params.alpha}
    recorder = record(FunctionLearner(q_values=lambda: table, epsilon=lambda: schedule.value,
                                      train_stats=lambda: stats, blocked=evaluator.blocked if masked else None,
                                      tie_keys=keys))
    timesteps, first = 0, True
    resumed = recorder.resumed_state
    if resumed is None and recorder.start_from is not None:  # harness train --from: a finished run's table
        table[:] = np.load(recorder.start_from)
    if resumed is not None:  # a checkpoint, taken between two episodes: the same objects, their saved state
        table[:] = resumed["table"]
        schedule.__dict__.update(restore_into(resumed["schedule"], schedule).__dict__)
        stats.update(resumed["stats"])
        env = restore_into(resumed["env"], env)
        rng, timesteps, first = resumed["generator"], resumed["timesteps"], False
        restore_rng(resumed["rng"])
    while True:
        _, info = env.reset(seed=config.seed if first else None)
        state = evaluator.state_of(info["position"], None, info.get("phase", 0))
        first, reward_sum, done = False, 0.0, False
        squared_td, updates = 0.0, 0
        while not done:
            moves = np.flatnonzero(allowed[state])
            if rng.random() < schedule.value:
                action = int(rng.choice(moves))
            else:
                action = greedy_move(table[state], moves, rng if at_random else None)
            _, reward, terminated, truncated, info = env.step(action)
            timesteps += 1
            schedule.step()
            nxt = evaluator.state_of(info["position"], info["heading"], info.get("phase", 0))
            best = table[nxt, free[nxt]].max() if config.aids.mask_target else table[nxt].max()
            target = td_target(reward, best, terminated, params.gamma)
            squared_td, updates = squared_td + (target - table[state, action]) ** 2, updates + 1
            table[state, action] = eq1(table[state, action], target, params.alpha)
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
        if recorder.checkpoint_due(timesteps):
            recorder.checkpoint({"table": table, "schedule": schedule, "stats": stats, "generator": rng,
                                 "env": env, "timesteps": timesteps}, timesteps)
    recorder.timesteps_run = timesteps  # a SIGINT's unfinished episode included
    np.save(run_dir / "qtable.npy", table)
    return int(table.size)
