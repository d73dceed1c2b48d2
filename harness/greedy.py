"""The greedy policy's path from the start, from one batched evaluation of Q over every free cell.

On a static map the observation is a function of the agent's cell alone, so the greedy action of every
cell comes from a single forward pass; the rollout then only follows a lookup table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from envs.gridmap import MOVES, Cell
from envs.gridnav import GridNavEnv
from envs.planning import count_turns

#: Q-values of a batch of observations: (N, height, width) float32 -> (N, 4).
QFunction = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class GreedyPath:
    """A greedy rollout: ``path`` the visited cells from S; ``outcome`` one of goal, collision, loop."""

    path: list[Cell]
    outcome: str

    @property
    def success(self) -> bool:
        return self.outcome == "goal"

    @property
    def steps(self) -> int:
        """Moves made; a final move into an obstacle counts as one step."""
        return len(self.path) - 1 + (self.outcome == "collision")

    @property
    def turns(self) -> int:
        return count_turns(self.path)


class GreedyEvaluator:
    """Rolls out the greedy policy of a Q-function on one environment's map.

    The rollout stops at the goal, at a collision (a move into an obstacle or off the grid) or when a cell
    repeats (a loop: a deterministic policy on a static map never leaves it).
    """

    def __init__(self, env: GridNavEnv) -> None:
        self.grid = env.grid
        self.cells: list[Cell] = self.grid.free_cells()
        self.index = {cell: i for i, cell in enumerate(self.cells)}
        self.observations = np.stack([env.observation_at(cell) for cell in self.cells])
        self._next = np.full((len(self.cells), 4), -1, dtype=np.int64)  # -1: collision
        for i, (row, col) in enumerate(self.cells):
            for action, (d_row, d_col) in enumerate(MOVES):
                self._next[i, action] = self.index.get((row + d_row, col + d_col), -1)
        self.blocked = self._next < 0

    def q_values(self, q_function: QFunction) -> np.ndarray:
        """Q-values of every free cell, shape (cells, 4), in `cells` order."""
        return np.asarray(q_function(self.observations), dtype=np.float64)

    def rollout(self, actions: np.ndarray) -> GreedyPath:
        """Follow ``actions`` (one per free cell, in `cells` order) from the start."""
        i = self.index[self.grid.start]
        goal = self.index[self.grid.goal]
        visited = {i}
        path = [self.cells[i]]
        while i != goal:
            j = int(self._next[i, actions[i]])
            if j < 0:
                return GreedyPath(path, "collision")
            if j in visited:
                path.append(self.cells[j])
                return GreedyPath(path, "loop")
            visited.add(j)
            path.append(self.cells[j])
            i = j
        return GreedyPath(path, "goal")
