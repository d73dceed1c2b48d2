"""One run's replay memory, as Stable-Baselines3's ``ReplayBuffer`` holds and samples it (SB3 2.9, one env,
``optimize_memory_usage=False``, ``handle_timeout_termination=True``).

A ring of ``capacity`` transitions (observation, next observation, action, reward, done); the oldest is
overwritten once full. ``done`` is stored as SB3 uses it in the TD target: ``done * (1 - timeout)``, which is 1
for a terminal step (goal, collision) and 0 for a step cut by the time limit (``TimeLimit.truncated``) and for
any other step. A minibatch is ``randint(0, capacity if full else size, batch)`` uniform indices, drawn from
the run's own legacy ``numpy.random.RandomState`` (SB3 draws the same numbers from numpy's global one).
"""

from __future__ import annotations

import numpy as np


def replay_bytes(capacity: int, obs_shape: tuple[int, ...]) -> int:
    """Bytes one run's memory holds: two float32 observations, an int64 action, a float32 reward and done."""
    return capacity * (2 * 4 * int(np.prod(obs_shape)) + 8 + 4 + 4)


class RunReplay:
    """The replay memory of one run (see the module docstring)."""

    def __init__(self, capacity: int, obs_shape: tuple[int, ...]) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, *obs_shape), dtype=np.float32)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.pos = 0
        self.full = False

    @property
    def size(self) -> int:
        """Transitions held."""
        return self.capacity if self.full else self.pos

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: int, reward: float, terminal: bool) -> None:
        """Store one transition; ``terminal``: the episode ended by termination, not by the time limit."""
        i = self.pos
        self.obs[i], self.next_obs[i] = obs, next_obs
        self.actions[i], self.rewards[i], self.dones[i] = action, reward, float(terminal)
        self.pos = (i + 1) % self.capacity
        self.full = self.full or self.pos == 0

    def sample_indices(self, rng: np.random.RandomState, batch_size: int) -> np.ndarray:
        """SB3's uniform minibatch indices (``BaseBuffer.sample``)."""
        return rng.randint(0, self.size, size=batch_size)
