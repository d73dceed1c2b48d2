"""Reference tabular Q-learning: the paper's Eq. 1, written apart from the harness, to check it.

A single file in the style of CleanRL: gymnasium, numpy and our ``envs`` only, no import of ``harness``. The
state is the robot's cell (on a static map the observation holds nothing else); the table starts at a fixed
value (section 3.1: "the Q table needs to be started with a fixed value"); ties between equal Q-values are
broken uniformly at random (Sutton and Barto's convention); every value the paper leaves unstated is the one
``experiments/m1-qlearning.yaml`` gives. It writes ``episodes.csv`` with the harness's columns.

    python tests/reference/qlearning.py --env-id GridNav-M1-v0 --seed 0 --out runs/ref/episodes.csv
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np

import envs  # noqa: F401 - registers GridNav-M1-v0 and GridNav-M2-v0

COLUMNS = ("episode", "timesteps", "steps", "reward", "success", "collision", "turns", "epsilon",
           "greedy_success", "greedy_steps", "greedy_turns", "greedy_outcome", "wall_seconds")


@dataclass
class Args:
    env_id: str = "GridNav-M1-v0"
    seed: int = 0
    episodes: int = 1000
    max_timesteps: int = 200_000  # unstated: a cap on environment steps
    alpha: float = 0.1  # Eq. 1's learning rate
    gamma: float = 0.95  # Eq. 1's discount
    initial_q: float = 0.0  # the table's fixed starting value
    epsilon_initial: float = 0.9  # Table 2, exploration factor
    epsilon_final: float = 0.01  # unstated: the minimum
    epsilon_decay: float = 0.99  # unstated: per episode
    out: str = "episodes.csv"


def q_update(q_old: float, reward: float, next_max: float, terminal: bool, alpha: float, gamma: float) -> float:
    """Eq. 1: Q_new(s_t, a_t) = (1 - alpha) Q_old(s_t, a_t) + alpha (r_t + gamma max_a Q(s_{t+1}, a)).

    A terminal s_{t+1} (goal or collision) has no future: its max is taken as 0. A time limit is not terminal.
    """
    future = 0.0 if terminal else gamma * next_max
    return (1 - alpha) * q_old + alpha * (reward + future)


def greedy(row: np.ndarray, rng: np.random.Generator) -> int:
    """argmax_a of one state's Q-values, ties broken uniformly at random."""
    return int(rng.choice(np.flatnonzero(row == row.max())))


def epsilon_at(args: Args, episode: int) -> float:
    """The exploration rate after ``episode`` finished episodes: max(min, initial x decay^episode)."""
    return max(args.epsilon_final, args.epsilon_initial * args.epsilon_decay**episode)


def greedy_rollout(table: np.ndarray, env: gym.Env, index: dict, rng: np.random.Generator) -> tuple:
    """Follow the greedy action from the start: (success, steps, turns, outcome goal/collision/loop).

    Ties are broken at random once per state, so the rollout follows one deterministic policy; it stops at the
    goal, at a collision (that move counts as a step) or on entering a cell already visited.
    """
    _, info = env.reset()
    policy: dict[int, int] = {}
    visited = {info["position"]}
    while True:
        s = index[info["position"]]
        action = policy.setdefault(s, greedy(table[s], rng))
        _, _, terminated, truncated, info = env.step(action)
        if info["collision"]:
            return False, info["steps"], info["turns"], "collision"
        if terminated:
            return True, info["steps"], info["turns"], "goal"
        if info["position"] in visited or truncated:
            return False, info["steps"], info["turns"], "loop"
        visited.add(info["position"])


def train(args: Args) -> list[dict]:
    """Q-learning by Eq. 1 with epsilon-greedy exploration for ``args.episodes`` episodes; one row per episode."""
    rng = np.random.default_rng(args.seed)
    eval_rng = np.random.default_rng(args.seed + 10_000)  # the greedy rollouts do not move training's stream
    env, probe = gym.make(args.env_id), gym.make(args.env_id)
    grid = env.unwrapped.grid
    index = {(r, c): r * grid.width + c for r in range(grid.height) for c in range(grid.width)}
    table = np.full((grid.height * grid.width, 4), args.initial_q)
    rows, timesteps, started = [], 0, time.perf_counter()
    for episode in range(args.episodes):
        epsilon = epsilon_at(args, episode)
        _, info = env.reset(seed=args.seed if episode == 0 else None)
        reward_sum, done = 0.0, False
        while not done:
            s = index[info["position"]]
            action = int(rng.integers(4)) if rng.random() < epsilon else greedy(table[s], rng)
            _, reward, terminated, truncated, info = env.step(action)
            s_next = index[info["position"]]
            table[s, action] = q_update(table[s, action], reward, table[s_next].max(), terminated, args.alpha,
                                        args.gamma)
            timesteps += 1
            reward_sum, done = reward_sum + reward, terminated or truncated
        g_success, g_steps, g_turns, g_outcome = greedy_rollout(table, probe, index, eval_rng)
        rows.append({"episode": episode + 1, "timesteps": timesteps, "steps": info["steps"], "reward": reward_sum,
                     "success": info["is_success"], "collision": info["collision"], "turns": info["turns"],
                     "epsilon": epsilon, "greedy_success": g_success, "greedy_steps": g_steps,
                     "greedy_turns": g_turns, "greedy_outcome": g_outcome,
                     "wall_seconds": round(time.perf_counter() - started, 3)})
        if timesteps >= args.max_timesteps:
            break
    return rows


def write_csv(rows: list[dict], path: str) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        parser.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default)
    return Args(**vars(parser.parse_args(argv)))


if __name__ == "__main__":
    arguments = parse_args()
    write_csv(train(arguments), arguments.out)
