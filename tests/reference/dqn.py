"""Reference deep Q-learning: the paper's Algorithm 1, written apart from the harness, to check it.

A single file in the style of CleanRL's ``dqn.py``: gymnasium, numpy, torch and our ``envs`` only, no import of
``harness``. Every value the paper states is Table 2's; every value it leaves unstated is the one
``experiments/m1.yaml`` / ``m2.yaml`` give in their comments (named ``# unstated`` below).
It writes ``episodes.csv`` with the harness's columns, so both are judged by the same convergence definitions.

    python tests/reference/dqn.py --env-id GridNav-M1-v0 --seed 0 --out runs/ref/episodes.csv
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import envs  # noqa: F401 - registers GridNav-M1-v0 and GridNav-M2-v0

COLUMNS = ("episode", "timesteps", "steps", "reward", "success", "collision", "turns", "epsilon",
           "greedy_success", "greedy_steps", "greedy_turns", "greedy_outcome", "wall_seconds")


@dataclass
class Args:
    env_id: str = "GridNav-M1-v0"
    seed: int = 0
    episodes: int = 1000  # the paper's x-axis of Figs. 7 and 9
    max_timesteps: int = 200_000  # unstated: a cap on environment steps
    learning_rate: float = 0.01  # Table 2
    gamma: float = 0.95  # Table 2, discount factor
    buffer_size: int = 20_000  # Table 2, memory
    batch_size: int = 32  # Table 2
    learning_starts: int = 32  # unstated: train once the memory holds one batch
    target_update_interval: int = 200  # unstated: Algorithm 1's C
    epsilon_initial: float = 0.9  # Table 2, exploration factor
    epsilon_final: float = 0.01  # unstated: Algorithm 1's minimum
    epsilon_decay: float = 0.99  # unstated: Algorithm 1's decay, once per episode
    out: str = "episodes.csv"


class QNetwork(nn.Module):
    """Fig. 3 / Table 1: the 2-D grid flattened, two Dense 128 ReLU layers, one output per action."""

    def __init__(self, cells: int, actions: int = 4) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Flatten(), nn.Linear(cells, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(),
                                 nn.Linear(128, actions))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ReplayMemory:
    """Algorithm 1's memory D of capacity N: a ring of (s, a, r, s', terminal), sampled uniformly."""

    def __init__(self, capacity: int, shape: tuple[int, ...]) -> None:
        self.obs = np.zeros((capacity, *shape), dtype=np.float32)
        self.next_obs = np.zeros((capacity, *shape), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminal = np.zeros(capacity, dtype=np.float32)
        self.capacity, self.size, self.head = capacity, 0, 0

    def add(self, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray, terminal: bool) -> None:
        i = self.head
        self.obs[i], self.actions[i], self.rewards[i], self.next_obs[i], self.terminal[i] = (
            obs, action, reward, next_obs, terminal)
        self.head, self.size = (i + 1) % self.capacity, min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, n: int) -> tuple[torch.Tensor, ...]:
        j = rng.integers(0, self.size, size=n)  # with replacement, as SB3's and CleanRL's buffers
        return tuple(torch.as_tensor(a[j]) for a in (self.obs, self.actions, self.rewards, self.next_obs,
                                                     self.terminal))


def td_step(q: QNetwork, q_target: QNetwork, optimizer: torch.optim.Optimizer, batch: tuple[torch.Tensor, ...],
            gamma: float) -> float:
    """One gradient step of Algorithm 1 on a minibatch; returns the loss.

    y_j = r_j if s_{j+1} is terminal, else r_j + gamma max_a' Q^-(s_{j+1}, a'); the loss is the mean of
    (y_j - Q(s_j, a_j))^2 over the batch (section 3.7: mean-squared error), minimised by Adam.
    """
    obs, actions, rewards, next_obs, terminal = batch
    with torch.no_grad():
        y = rewards + gamma * (1.0 - terminal) * q_target(next_obs).max(dim=1).values
    q_sa = q(obs).gather(1, actions[:, None]).squeeze(1)
    loss = ((y - q_sa) ** 2).mean()
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return loss.item()


def epsilon_at(args: Args, episode: int) -> float:
    """Algorithm 1's exploration rate after ``episode`` finished episodes: max(min, initial x decay^episode)."""
    return max(args.epsilon_final, args.epsilon_initial * args.epsilon_decay**episode)


def greedy_rollout(q: QNetwork, env: gym.Env) -> tuple[bool, int, int, str]:
    """Follow argmax_a Q(s, a) from the start: (success, steps, turns, outcome goal/collision/loop).

    It stops at the goal, at a collision (that move counts as a step) or on entering a cell already visited
    (a deterministic policy on a static map then loops for ever).
    """
    obs, info = env.reset()
    visited = {info["position"]}
    while True:
        with torch.no_grad():
            action = int(q(torch.as_tensor(obs[None])).argmax(dim=1)[0])
        obs, _, terminated, truncated, info = env.step(action)
        if info["collision"]:
            return False, info["steps"], info["turns"], "collision"
        if terminated:
            return True, info["steps"], info["turns"], "goal"
        if info["position"] in visited or truncated:
            return False, info["steps"], info["turns"], "loop"
        visited.add(info["position"])


def train(args: Args) -> list[dict]:
    """Algorithm 1 for ``args.episodes`` episodes (or ``args.max_timesteps`` steps); one row per episode."""
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    env, probe = gym.make(args.env_id), gym.make(args.env_id)
    shape = env.observation_space.shape
    q = QNetwork(int(np.prod(shape)))
    q_target = QNetwork(int(np.prod(shape)))
    q_target.load_state_dict(q.state_dict())  # theta^- = theta
    optimizer = torch.optim.Adam(q.parameters(), lr=args.learning_rate)
    memory = ReplayMemory(args.buffer_size, shape)
    rows, timesteps, started = [], 0, time.perf_counter()
    for episode in range(args.episodes):
        epsilon = epsilon_at(args, episode)
        obs, _ = env.reset(seed=args.seed if episode == 0 else None)
        reward_sum, done = 0.0, False
        while not done:
            if rng.random() < epsilon:
                action = int(rng.integers(4))
            else:
                with torch.no_grad():
                    action = int(q(torch.as_tensor(obs[None])).argmax(dim=1)[0])
            next_obs, reward, terminated, truncated, info = env.step(action)
            memory.add(obs, action, reward, next_obs, terminated)  # a time limit is not terminal: bootstrap
            timesteps += 1
            if timesteps > args.learning_starts:
                td_step(q, q_target, optimizer, memory.sample(rng, args.batch_size), args.gamma)
            if timesteps % args.target_update_interval == 0:
                q_target.load_state_dict(q.state_dict())  # every C steps, Q^- = Q
            obs, reward_sum, done = next_obs, reward_sum + reward, terminated or truncated
        g_success, g_steps, g_turns, g_outcome = greedy_rollout(q, probe)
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
    torch.set_num_threads(1)
    arguments = parse_args()
    write_csv(train(arguments), arguments.out)
