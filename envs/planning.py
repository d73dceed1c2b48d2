"""Planners on a `GridMap`: the optimum every learned path is reported against.

A path is the list of cells ``(row, col)`` (``(floor, row, col)`` on a voxel map) from S to G inclusive; its length
is ``len(path) - 1`` steps. A turn is a change of direction between two consecutive moves (a reversal counts as a
turn; in 3-D, from a move along a floor to one between floors and back too).
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from envs.gridmap import Cell, GridMap, load_map, moves_for

MapLike = GridMap | str | Path


def count_turns(path: Sequence[Cell]) -> int:
    """Number of changes of direction along ``path`` (a list of 4-adjacent cells, or 6-adjacent voxels).

    Repeated consecutive cells (a blocked move that left the agent in place) are ignored.
    """
    turns = 0
    heading: tuple[int, ...] | None = None
    for a, b in itertools.pairwise(path):
        move = tuple(j - i for i, j in zip(a, b, strict=True))
        if not any(move):
            continue
        if heading is not None and move != heading:
            turns += 1
        heading = move
    return turns


def distances_to(grid: GridMap, target: Cell | None = None) -> np.ndarray:
    """BFS distance in steps from every cell to ``target`` (default: the goal); -1 where unreachable."""
    target = grid.goal if target is None else target
    dist = np.full(grid.shape, -1, dtype=np.int64)
    dist[target] = 0
    queue = deque([target])
    while queue:
        cell = queue.popleft()
        for _, nxt in grid.neighbours(cell):
            if dist[nxt] < 0:
                dist[nxt] = dist[cell] + 1
                queue.append(nxt)
    return dist


def shortest_path(spec: MapLike) -> list[Cell] | None:
    """A shortest S-to-G path by breadth-first search, or None when G is unreachable.

    Ties are broken by action order (up, down, left, right), so the result is deterministic.
    """
    grid = load_map(spec)
    dist = distances_to(grid)
    if dist[grid.start] < 0:
        return None
    path = [grid.start]
    while path[-1] != grid.goal:
        cell = path[-1]
        path.append(next(n for _, n in grid.neighbours(cell) if dist[n] == dist[cell] - 1))
    return path


def fewest_turn_shortest_path(spec: MapLike) -> list[Cell] | None:
    """Among the shortest S-to-G paths, one with the fewest turns; None when G is unreachable.

    Dijkstra over (cell, heading) states with the cost (steps, turns) compared lexicographically.
    """
    grid = load_map(spec)
    start_state = (grid.start, -1)
    best: dict[tuple[Cell, int], tuple[int, int]] = {start_state: (0, 0)}
    parent: dict[tuple[Cell, int], tuple[Cell, int]] = {}
    heap: list[tuple[int, int, Cell, int]] = [(0, 0, grid.start, -1)]
    while heap:
        steps, turns, cell, heading = heapq.heappop(heap)
        if best.get((cell, heading)) != (steps, turns):
            continue
        if cell == grid.goal:
            return _unwind(parent, (cell, heading))
        for action, nxt in grid.neighbours(cell):
            cost = (steps + 1, turns + (heading not in (-1, action)))
            state = (nxt, action)
            if state not in best or cost < best[state]:
                best[state] = cost
                parent[state] = (cell, heading)
                heapq.heappush(heap, (*cost, nxt, action))
    return None


def _unwind(parent: dict[tuple[Cell, int], tuple[Cell, int]], state: tuple[Cell, int]) -> list[Cell]:
    path = [state[0]]
    while state in parent:
        state = parent[state]
        path.append(state[0])
    return path[::-1]


def optimum(spec: MapLike) -> dict[str, int]:
    """The planner's optimum: ``path_length`` (steps) and ``turns`` of the fewest-turn shortest path."""
    path = fewest_turn_shortest_path(spec)
    if path is None:
        raise ValueError("the goal is unreachable from the start")
    return {"path_length": len(path) - 1, "turns": count_turns(path)}


def path_actions(path: Sequence[Cell]) -> list[int]:
    """The actions (0 up, 1 down, 2 left, 3 right; 4 a floor up, 5 a floor down on a voxel map) that follow
    ``path``."""
    if not path:
        return []
    moves = moves_for(len(path[0]))
    return [moves.index(tuple(j - i for i, j in zip(a, b, strict=True))) for a, b in itertools.pairwise(path)]


def space_time_path(spec: MapLike, schedule: np.ndarray) -> list[Cell] | None:
    """The shortest S-to-G path that never collides with movers whose cells are known at every step; among the
    shortest, one with the fewest turns; None when there is none.

    ``schedule`` (period, movers, 2) holds the movers' cells at t = 0 .. period - 1 and repeats
    (`envs.movers.patrol_schedule`). A step from cell x at time t to x' collides when x' holds a mover at t
    (moving into it, a swap included) or at t + 1 (a mover moving into the robot), the environment's rules. The
    robot has no wait action, so waiting means a detour. Dijkstra with the cost (steps, turns) compared
    lexicographically over states (cell, t mod period, heading): finite, so the search ends.
    """
    grid = load_map(spec)
    period = len(schedule)
    occupied = [set(map(tuple, schedule[t].tolist())) for t in range(period)]
    start_state = (grid.start, 0, -1)
    best: dict[tuple[Cell, int, int], tuple[int, int]] = {start_state: (0, 0)}
    parent: dict[tuple[Cell, int, int], tuple[Cell, int, int]] = {}
    heap: list[tuple[int, int, Cell, int, int]] = [(0, 0, grid.start, 0, -1)]
    while heap:
        steps, turns, cell, phase, heading = heapq.heappop(heap)
        state = (cell, phase, heading)
        if best.get(state) != (steps, turns):
            continue
        if cell == grid.goal:
            path = [cell]
            while state in parent:
                state = parent[state]
                path.append(state[0])
            return path[::-1]
        after = (phase + 1) % period
        for action, nxt in grid.neighbours(cell):
            if nxt in occupied[phase] or nxt in occupied[after]:
                continue
            cost = (steps + 1, turns + (heading not in (-1, action)))
            new = (nxt, after, action)
            if new not in best or cost < best[new]:
                best[new] = cost
                parent[new] = state
                heapq.heappush(heap, (*cost, nxt, after, action))
    return None


def dynamic_optimum(spec: MapLike, schedule: np.ndarray | None) -> dict[str, int | bool]:
    """The optimum a learned path on a map with movers is reported against: with the movers' ``schedule``
    known (patrols), the `space_time_path`'s ``path_length`` and ``turns``, ``lower_bound`` False; without it
    (random movers, patrols drawn at reset), the static `optimum` with ``lower_bound`` True (movers can only
    lengthen a path). ``reachable`` is False when no collision-free path exists."""
    if schedule is None or schedule.shape[1] == 0:
        return {**optimum(spec), "lower_bound": schedule is None, "reachable": True}
    path = space_time_path(spec, schedule)
    if path is None:
        return {"path_length": -1, "turns": -1, "lower_bound": False, "reachable": False}
    return {"path_length": len(path) - 1, "turns": count_turns(path), "lower_bound": False, "reachable": True}


def env_optimum(env: object) -> dict[str, int | bool]:
    """The optimum a learned path on a GridNav environment (unwrapped) is reported against: `optimum` of its map
    without movers (today's ``path_length`` and ``turns``), else `dynamic_optimum` with its `mover_schedule`; an
    environment with an ``optimum`` method of its own (the continuous world) reports that."""
    if callable(getattr(env, "optimum", None)):
        return env.optimum()  # type: ignore[attr-defined]
    if not getattr(env, "n_movers", 0):
        return optimum(env.grid)  # type: ignore[attr-defined]
    return dynamic_optimum(env.grid, env.mover_schedule)  # type: ignore[attr-defined]
