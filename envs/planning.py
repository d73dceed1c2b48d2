"""Planners on a `GridMap`: the optimum every learned path is reported against.

A path is the list of cells ``(row, col)`` from S to G inclusive; its length is ``len(path) - 1`` steps.
A turn is a change of direction between two consecutive moves (a reversal counts as a turn).
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from envs.gridmap import MOVES, Cell, GridMap, load_map

MapLike = GridMap | str | Path


def count_turns(path: Sequence[Cell]) -> int:
    """Number of changes of direction along ``path`` (a list of 4-adjacent cells).

    Repeated consecutive cells (a blocked move that left the agent in place) are ignored.
    """
    turns = 0
    heading: Cell | None = None
    for (r0, c0), (r1, c1) in itertools.pairwise(path):
        move = (r1 - r0, c1 - c0)
        if move == (0, 0):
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
    """The actions (0 up, 1 down, 2 left, 3 right) that follow ``path``."""
    return [MOVES.index((r1 - r0, c1 - c0)) for (r0, c0), (r1, c1) in itertools.pairwise(path)]
