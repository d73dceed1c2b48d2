"""Wrappers of the grid environment that change what the agent learns from, never what is reported."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from envs.gridmap import Cell


class PotentialShaping(gym.Wrapper):
    """Potential-based reward shaping with the known target (Ng, Harada and Russell, 1999).

    The agent receives ``r + F`` with ``F = gamma * phi(s') - phi(s)``, ``phi(s') = 0`` after a terminal step, and
    ``phi(s) = -scale * manhattan(s, goal) / (height + width - 2)``: 0 at the goal, ``-scale`` at the far corner.
    On an environment with a ``goal_distance`` of its own (the continuous world: the straight-line distance to
    G's centre over the map's diagonal), ``phi(s) = -scale * goal_distance(position)``.
    Such an F leaves the optimal policy unchanged for discount ``gamma``. The paper's assumptions allow it: the
    target location is an input of Algorithm 1 and localization is perfect. The unshaped reward stays in
    ``info["paper_reward"]``, which is what the harness reports.

    Args:
        env: a GridNav environment (possibly wrapped).
        gamma: the learner's discount factor.
        scale: the potential's magnitude at the greatest possible distance.
    """

    def __init__(self, env: gym.Env, gamma: float, scale: float = 1.0) -> None:
        super().__init__(env)
        grid = env.unwrapped.grid
        self.gamma = float(gamma)
        self.goal: Cell = grid.goal
        self.norm = float(scale) / max(1, grid.height + grid.width - 2)
        self.scale = float(scale)
        self._distance = getattr(env.unwrapped, "goal_distance", None)
        self._phi = 0.0

    def potential(self, cell: Cell) -> float:
        """phi(cell) = -scale * manhattan(cell, goal) / (height + width - 2) (or the environment's
        ``goal_distance`` of a continuous position, times -scale)."""
        if self._distance is not None:
            return -self.scale * self._distance(cell)
        return -self.norm * (abs(cell[0] - self.goal[0]) + abs(cell[1] - self.goal[1]))

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._phi = self.potential(info["position"])
        return obs, info

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        phi_next = 0.0 if terminated else self.potential(info["position"])
        info["paper_reward"] = reward
        shaped = reward + self.gamma * phi_next - self._phi
        self._phi = phi_next
        return obs, float(shaped), terminated, truncated, info
