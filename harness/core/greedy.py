"""The greedy policy's path from the start, from one batched evaluation of Q over every state.

On a static map the observation is a function of the agent's cell (and, with ``observe_heading``, its heading)
alone, so the greedy action of every state comes from a single forward pass; the rollout then only follows a
lookup table. Every state's observation holds the whole grid, so all of them together take states x cells values:
up to `CACHE_VALUES` they are built once and kept (M1, M2, obstacle-free maps up to 45x45); beyond, they are built
in chunks of that size for each evaluation, so memory grows with the map, not with the map squared. Voxel maps
(`envs.world3d`) are read alike: their cells are (floor, row, col) and their moves the six of
`envs.gridmap.MOVES_3D`.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from envs.gridmap import Cell
from envs.gridnav import NO_HEADING, GridNavEnv
from envs.planning import count_turns

#: Q-values of a batch of observations: (N, *observation shape) float32 -> (N, actions), 4 actions (6 on a voxel
#: map).
QFunction = Callable[[np.ndarray], np.ndarray]
#: Observation values (float32, 16 MiB) kept precomputed, and the size of one chunk on larger maps.
CACHE_VALUES = 1 << 22
#: A state: the agent's cell and heading (the last move's action; None when the env does not observe it).
State = tuple[Cell, int | None]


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

    States are every free cell (times the 5 headings None, up, down, left, right when the env observes its
    heading, 7 on a voxel map with rise and descend; times the phases 0 .. period - 1 of the movers' common period
    when the env has movers), in `states` order, phase by phase; `states` holds each state's (cell, heading) and
    `phases` its phase. `observation_chunks` gives their observations, `blocked` their moves the action masks
    refuse (into obstacles, or into a cell a mover holds now).
    The rollout stops at the goal, at a collision (a move into an obstacle or off the grid, or one colliding with
    a mover) or when a state repeats (a loop: a deterministic policy on a map whose movers repeat never leaves it).
    Movers must be the same in every episode (`GridNavEnv.mover_schedule`); a map drawn at each reset is read as
    the map the environment holds now (a copy of the environment is kept, so later resets do not change it).
    """

    def __init__(self, env: GridNavEnv) -> None:
        if getattr(env, "map_draw", None) is not None:
            env = copy.copy(env)  # a reset rebinds the map it draws; the copy keeps this one
        self.grid = env.grid
        schedule = getattr(env, "mover_schedule", None)
        if getattr(env, "n_movers", 0) and schedule is None:
            raise ValueError("a greedy evaluation needs movers that are the same in every episode (mover_rule "
                             "patrol with the map file's patrol lines)")
        moves = self.grid.moves
        self.schedule = np.zeros((1, 0, len(moves[0])), dtype=np.int64) if schedule is None else schedule
        period = len(self.schedule)
        self.cells: list[Cell] = self.grid.free_cells()
        self.with_heading = bool(env.observe_heading)
        headings: tuple[int | None, ...] = (None, *range(len(moves))) if self.with_heading else (None,)
        self.states: list[State] = [(cell, h) for _ in range(period) for cell in self.cells for h in headings]
        self.phases: list[int] = [t for t in range(period) for _ in self.cells for _ in headings]
        self.index = {(*state, t): i for i, (state, t) in enumerate(zip(self.states, self.phases, strict=True))}
        self._observe = env.observation_at
        self._shape = env.observation_space.shape
        self.chunk_states = max(1, CACHE_VALUES // int(np.prod(self._shape)))
        self._cached = self._build(0, len(self.states)) if len(self.states) <= self.chunk_states else None
        occupied = [set(map(tuple, cells.tolist())) for cells in self.schedule]
        self._next = np.full((len(self.states), len(moves)), -1, dtype=np.int64)  # -1: collision
        self.blocked = np.ones((len(self.states), len(moves)), dtype=bool)
        for i, (here, _) in enumerate(self.states):
            now, after = self.phases[i], (self.phases[i] + 1) % period
            around = [tuple(c + d for c, d in zip(here, move, strict=True)) for move in moves]
            for action, cell in enumerate(around):
                j = self.index.get((cell, action if self.with_heading else None, after), -1)
                self.blocked[i, action] = j < 0 or cell in occupied[now]
                # A mover moving into the robot's new cell collides too, but no mask can know it in advance.
                self._next[i, action] = -1 if self.blocked[i, action] or cell in occupied[after] else j
            if self.blocked[i].all():  # movers hold every free neighbour: the masks fall back to the walls'
                self.blocked[i] = [(cell, a if self.with_heading else None, after) not in self.index
                                   for a, cell in enumerate(around)]

    def state_of(self, cell: Cell, heading: int | None = None, phase: int = 0) -> int:
        """Index of the state of an agent at ``cell`` whose last move was ``heading`` (None or ``NO_HEADING``
        before the first), at the movers' ``phase``."""
        known = heading is not None and heading != NO_HEADING
        return self.index[(cell, heading if self.with_heading and known else None, phase)]

    def _build(self, start: int, stop: int) -> np.ndarray:
        states = self.states[start:stop]
        batch = np.empty((len(states), *self._shape), dtype=np.float32)  # filled in place: no list of copies
        for k, (cell, heading) in enumerate(states):
            movers = self.schedule[self.phases[start + k]]
            batch[k] = self._observe(cell, heading, movers) if len(movers) else self._observe(cell, heading)
        return batch

    def observation_chunks(self) -> Iterator[np.ndarray]:
        """The observations of every state in `states` order, in arrays of at most `chunk_states` states."""
        if self._cached is not None:
            yield self._cached
            return
        for start in range(0, len(self.states), self.chunk_states):
            yield self._build(start, start + self.chunk_states)

    @property
    def cached_observations(self) -> np.ndarray | None:
        """Every state's observation, built once (shape (states, *observation shape)); None on a map too large
        for the cache."""
        return self._cached

    @property
    def observations(self) -> np.ndarray:
        """Every state's observation in one array, shape (states, *observation shape); on a map too large for
        the cache this allocates states x cells values (`q_values` does not need it)."""
        return self._cached if self._cached is not None else self._build(0, len(self.states))

    def q_values(self, q_function: QFunction) -> np.ndarray:
        """Q-values of every state, shape (states, actions), in `states` order, evaluated chunk by chunk."""
        return np.concatenate([np.asarray(q_function(obs), dtype=np.float64) for obs in self.observation_chunks()])

    def rollout(self, actions: np.ndarray) -> GreedyPath:
        """Follow ``actions`` (one per state, in `states` order) from the start."""
        i = self.state_of(self.grid.start)
        visited = {i}
        path = [self.grid.start]
        while path[-1] != self.grid.goal:
            j = int(self._next[i, actions[i]])
            if j < 0:
                return GreedyPath(path, "collision")
            path.append(self.states[j][0])
            if j in visited:
                return GreedyPath(path, "loop")
            visited.add(j)
            i = j
        return GreedyPath(path, "goal")
