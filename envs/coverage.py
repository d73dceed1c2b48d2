"""Covering an area: the robot must visit every free cell of a map (the paper's last named next step), and a
classical coverage planner to measure a learned tour against.

`CoverageEnv` (``GridNav-Coverage-v0``) is the grid world of `envs.gridnav` with another task: the map's ``S``
is the start, its ``G`` is an ordinary free cell, and the episode ends when every free cell reachable from S has
been visited. `boustrophedon_tour` is our planner: the back-and-forth sweep along the columns, with a
breadth-first walk to the nearest uncovered cell whenever the sweep is boxed in (the classical boustrophedon
coverage with BFS backtracking). `coverage_optimum` gives its tour and the lower bound of any tour: reachable
free cells - 1 steps (each move covers at most one new cell).
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.gridmap import MOVES, Cell, GridMap, load_map
from envs.gridnav import COLLISION_MODES, NO_HEADING
from envs.planning import count_turns, distances_to

#: Cell codes of the observation (``encoding="codes"``): uncovered free 0, obstacle -1, covered 0.5, robot 1.
UNCOVERED, OBSTACLE, COVERED, ROBOT = 0.0, -1.0, 0.5, 1.0
ENCODINGS = ("codes", "onehot")


def reachable_cells(grid: GridMap, start: Cell | None = None) -> list[Cell]:
    """The free cells reachable from ``start`` (default: S), in row-major order: the cells to cover."""
    dist = distances_to(grid, grid.start if start is None else start)
    return [cell for cell in grid.free_cells() if dist[cell] >= 0]


def boustrophedon_tour(grid: GridMap, along: Literal["columns", "rows"] = "columns") -> list[Cell]:
    """A coverage tour from S: every reachable free cell visited, as a path of 4-adjacent cells.

    The sweep runs ``along`` the columns (or the rows): from each cell it takes the first uncovered neighbour in
    the order (the current sweep direction, its opposite, the current shift direction, its opposite), starting
    as down and right (right and down along rows), so it goes down a column, shifts across, comes up the next;
    with no uncovered neighbour it walks the shortest path to the nearest uncovered cell (breadth-first, ties in
    action order).
    """
    todo = set(reachable_cells(grid))
    cell = grid.start
    sweep, shift = (1, 3) if along == "columns" else (3, 1)  # `MOVES` indices: 1 down, 3 right
    todo.discard(cell)
    tour = [cell]
    while todo:
        options = (sweep, sweep ^ 1, shift, shift ^ 1)  # 0/1 and 2/3 are opposite moves
        step = next(((a, n) for a in options for n in [(cell[0] + MOVES[a][0], cell[1] + MOVES[a][1])]
                     if n in todo), None)
        hop = [cell, step[1]] if step is not None else _path_to_nearest(grid, cell, todo)
        tour.extend(hop[1:])
        cell = hop[-1]
        action = MOVES.index((hop[-1][0] - hop[-2][0], hop[-1][1] - hop[-2][1]))
        sweep, shift = (action, shift) if action // 2 == sweep // 2 else (sweep, action)
        todo.discard(cell)
    return tour


def _path_to_nearest(grid: GridMap, source: Cell, targets: set[Cell]) -> list[Cell]:
    """The shortest path from ``source`` to the nearest cell of ``targets`` (BFS in action order)."""
    parent: dict[Cell, Cell | None] = {source: None}
    queue = deque([source])
    while queue:
        cell = queue.popleft()
        if cell in targets:
            path = [cell]
            while parent[path[-1]] is not None:
                path.append(parent[path[-1]])
            return path[::-1]
        for _, nxt in grid.neighbours(cell):
            if nxt not in parent:
                parent[nxt] = cell
                queue.append(nxt)
    raise ValueError("no target is reachable")  # cannot happen: targets are reachable cells


def coverage_optimum(spec: GridMap | str | Path) -> dict[str, int]:
    """What a coverage tour is measured against: ``cells`` to cover (reachable free cells, S included),
    ``lower_bound`` (cells - 1 steps), and the shorter `boustrophedon_tour` (along columns or along rows; the
    columns' on a tie): its ``tour_length`` (steps) and ``tour_turns``."""
    grid = load_map(spec)
    tour = min((boustrophedon_tour(grid, along) for along in ("columns", "rows")), key=len)
    cells = len(reachable_cells(grid))
    return {"cells": cells, "lower_bound": cells - 1, "tour_length": len(tour) - 1, "tour_turns": count_turns(tour)}


class CoverageEnv(gym.Env):
    """A robot covering every free cell of a grid map.

    ## Action Space
    ``Discrete(4)``: 0 up, 1 down, 2 left, 3 right (`envs.gridmap.MOVES`).

    ## Observation Space
    ``codes``: ``Box(-1, 1, (height, width), float32)``: uncovered free 0.0, obstacle -1.0, covered 0.5, the
    robot 1.0 (the cells it stood on, S included, are covered). ``onehot``: ``Box(0, 1, (3, height, width))``,
    0/1 planes of obstacles, covered cells and the robot.

    ## Rewards
    ``cell_reward`` (default 1.0) for each move onto a cell not covered yet, 0 for a move onto a covered one,
    -1 for a move into an obstacle or off the grid (the paper's collision reward).

    ## Termination
    ``terminated`` when every free cell reachable from S is covered (``info["is_success"]``), or on a collision
    with ``on_collision="terminate"``; with ``"stay"`` (the default) the robot stays and the episode goes on.
    ``truncated`` only from the time limit (``max_episode_steps``, 1000 as registered).

    ``info``: ``position``, ``heading``, ``steps``, ``turns`` (changes of direction), ``covered`` (cells),
    ``coverage`` (covered / cells to cover, in [0, 1]), ``is_success``, ``collision``, and the measures of a
    rollout as the continuous world gives them: ``path_length`` (cells moved) and ``heading_change`` (the total
    absolute turning in radians: pi/2 a turn, pi a reversal).

    Args:
        map: any flat map (`envs.gridmap.load_map`); M1 by default. Its G is an ordinary free cell.
        on_collision: ``"stay"`` or ``"terminate"``.
        cell_reward: reward of covering a new cell (> 0).
        encoding: ``"codes"`` or ``"onehot"``.
        render_mode: ``"ansi"`` or None.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 8}

    def __init__(self, map: GridMap | str | Path = "m1",  # noqa: A002 - the public keyword of gymnasium.make
                 on_collision: Literal["stay", "terminate"] = "stay", cell_reward: float = 1.0,
                 encoding: Literal["codes", "onehot"] = "codes", render_mode: str | None = None) -> None:
        if on_collision not in COLLISION_MODES:
            raise ValueError(f"on_collision must be one of {COLLISION_MODES}, got {on_collision!r}")
        if not 0 < cell_reward < np.inf:
            raise ValueError(f"cell_reward must be > 0 and finite, got {cell_reward!r}")
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.grid = load_map(map)
        if self.grid.obstacles.ndim != 2:
            raise ValueError(f"{self.grid.source}: coverage runs on flat maps; this one has floors")
        self.on_collision, self.cell_reward, self.encoding = on_collision, float(cell_reward), encoding
        self.render_mode = render_mode
        self.targets = len(reachable_cells(self.grid))
        self.action_space = spaces.Discrete(4)
        shape = self.grid.shape if encoding == "codes" else (3, *self.grid.shape)
        self.observation_space = spaces.Box(-1.0 if encoding == "codes" else 0.0, 1.0, shape=shape,
                                            dtype=np.float32)
        self.covered = np.zeros(self.grid.shape, dtype=bool)
        self.position: Cell = self.grid.start
        self.heading: int | None = None
        self.steps = self.turns = self.moved = 0
        self.heading_change = 0.0

    def optimum(self) -> dict[str, int]:
        """The optimum a learned tour is reported against: the planner's tour (``path_length``, ``turns``, from
        `coverage_optimum`) and ``lower_bound_steps``, cells to cover - 1."""
        optimum = coverage_optimum(self.grid)
        return {"path_length": optimum["tour_length"], "turns": optimum["tour_turns"],
                "lower_bound_steps": optimum["lower_bound"], "cells": optimum["cells"]}

    def _observe(self) -> np.ndarray:
        if self.encoding == "onehot":
            obs = np.zeros((3, *self.grid.shape), dtype=np.float32)
            obs[0][self.grid.obstacles] = 1.0
            obs[1][self.covered] = 1.0
            obs[2][self.position] = 1.0
            return obs
        obs = np.where(self.grid.obstacles, OBSTACLE, UNCOVERED).astype(np.float32)
        obs[self.covered] = COVERED
        obs[self.position] = ROBOT
        return obs

    def _info(self, collision: bool = False) -> dict[str, Any]:
        covered = int(self.covered.sum())
        return {"position": self.position, "heading": NO_HEADING if self.heading is None else self.heading,
                "steps": self.steps, "turns": self.turns, "covered": covered, "coverage": covered / self.targets,
                "is_success": covered == self.targets, "collision": collision, "path_length": float(self.moved),
                "heading_change": self.heading_change}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.covered[:] = False
        self.position, self.heading, self.steps, self.turns, self.moved = self.grid.start, None, 0, 0, 0
        self.heading_change = 0.0
        self.covered[self.position] = True
        return self._observe(), self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        action = int(action)
        target = (self.position[0] + MOVES[action][0], self.position[1] + MOVES[action][1])
        self.steps += 1
        if not self.grid.is_free(target):
            return self._observe(), -1.0, self.on_collision == "terminate", False, self._info(collision=True)
        if self.heading is not None and action != self.heading:
            self.turns += 1
            self.heading_change += math.pi if action ^ 1 == self.heading else math.pi / 2  # 0/1, 2/3 opposite
        self.heading, self.position = action, target
        self.moved += 1
        reward = 0.0 if self.covered[target] else self.cell_reward
        self.covered[target] = True
        info = self._info()
        return self._observe(), reward, info["is_success"], False, info

    def action_masks(self) -> np.ndarray:
        """Bool array of the 4 actions, True where the move leads into a free cell (sb3-contrib convention)."""
        row, col = self.position
        return np.array([self.grid.is_free((row + dr, col + dc)) for dr, dc in MOVES])

    def render(self) -> str | None:
        """``ansi``: the map with ``A`` the robot, ``o`` covered cells, ``.`` uncovered, ``#`` obstacles."""
        if self.render_mode != "ansi":
            return None
        rows = []
        for r in range(self.grid.height):
            rows.append("".join("A" if (r, c) == self.position else "#" if self.grid.obstacles[r, c]
                                else "o" if self.covered[r, c] else "." for c in range(self.grid.width)))
        return "\n".join(rows) + "\n"
