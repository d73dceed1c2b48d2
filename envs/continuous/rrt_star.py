"""RRT* (Karaman and Frazzoli, 2011) for the disc robot of the continuous world, from S's centre to G's.

Plain RRT*, not RRT*-AB: each of ``samples`` iterations draws a point uniformly in the disc's free box
``[r, width - r] x [r, height - r]`` (G's centre instead with probability ``goal_bias``), steers from the
nearest tree node towards it by at most ``step`` cells, and, when that move is collision-free
(`geometry.segments_free`, exact for segments), adds the new node with the cheapest collision-free parent among
the nodes within the shrinking radius ``min(step, gamma * sqrt(log n / n))``, then rewires those neighbours
through it when that is shorter. A node within ``step`` of G's centre with a free segment to it offers a path;
the shortest found is returned. Every random draw comes from one ``numpy`` generator seeded by ``seed``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from envs.continuous.geometry import boxes_near, cell_centre, obstacle_boxes, segments_free
from envs.gridmap import GridMap


@dataclass(frozen=True)
class RRTResult:
    """One planning run: ``path`` (k, 2) from S's centre to G's (None when none was found within the budget),
    its ``length`` in cells (inf without a path), the tree's ``nodes``, and ``seconds`` of planning."""

    path: np.ndarray | None
    length: float
    nodes: int
    seconds: float

    @property
    def success(self) -> bool:
        return self.path is not None


def rrt_star(grid: GridMap, radius: float, samples: int = 2000, seed: int = 0, step: float = 1.0,
             goal_bias: float = 0.05, gamma: float = 6.0) -> RRTResult:
    """Plan with RRT* on ``grid`` for a disc of ``radius`` cells within a budget of ``samples`` draws.

    ``step`` (cells) bounds every tree edge, ``goal_bias`` is the chance of drawing G's centre, ``gamma`` the
    scale of the rewiring radius; ``seconds`` counts the whole call."""
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    began = time.perf_counter()
    rng = np.random.default_rng(seed)
    boxes = obstacle_boxes(grid)
    size = (float(grid.width), float(grid.height))
    low, high = np.array([radius, radius]), np.array(size) - radius
    start, goal = cell_centre(grid.start), cell_centre(grid.goal)
    nodes = np.empty((samples + 1, 2))
    nodes[0] = start
    parent = np.full(samples + 1, -1)
    cost = np.zeros(samples + 1)
    count = 1
    to_goal: list[int] = []  # nodes with a free segment of at most ``step`` to G's centre

    def free(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        near_boxes = boxes_near(boxes, np.vstack([a, b]), radius)
        return segments_free(a, b, near_boxes, radius, size, slack=0.0)

    for _ in range(samples):
        target = goal if rng.random() < goal_bias else rng.uniform(low, high)
        tree = nodes[:count]
        nearest = int(np.argmin(np.sum((tree - target) ** 2, axis=1)))
        offset = target - tree[nearest]
        distance = float(np.hypot(*offset))
        new = target if distance <= step else tree[nearest] + offset * (step / distance)
        if not free(tree[nearest][None], new[None])[0]:
            continue
        reach = min(step, gamma * np.sqrt(np.log(count + 1) / (count + 1)))
        gaps = np.hypot(*(tree - new).T)
        near = np.nonzero(gaps <= reach)[0]
        near = np.union1d(near, [nearest])
        ok = free(tree[near], np.repeat(new[None], len(near), axis=0))
        near = near[ok]
        through = cost[near] + gaps[near]
        chosen = int(near[np.argmin(through)])
        nodes[count], parent[count], cost[count] = new, chosen, float(through.min())
        rewire = near[cost[count] + gaps[near] < cost[near] - 1e-12]
        for node in rewire:  # a shorter way to these neighbours: through the new node
            _shift_subtree(parent, cost, node, cost[count] + gaps[node] - cost[node], count)
            parent[node] = count
        gap = float(np.hypot(*(goal - new)))
        if gap <= step and free(new[None], goal[None])[0]:
            to_goal.append(count)
        count += 1
    seconds = time.perf_counter() - began
    if not to_goal:
        return RRTResult(None, np.inf, count, seconds)
    ends = np.array(to_goal)  # rewiring may have shortened their costs since they joined: compare them now
    node = int(ends[np.argmin(cost[ends] + np.hypot(*(nodes[ends] - goal).T))])
    path = [goal, nodes[node]]
    while parent[node] >= 0:
        node = int(parent[node])
        path.append(nodes[node])
    path_array = np.array(path[::-1])
    length = float(np.sum(np.hypot(*np.diff(path_array, axis=0).T)))
    return RRTResult(path_array, length, count, seconds)


def _shift_subtree(parent: np.ndarray, cost: np.ndarray, root: int, change: float, count: int) -> None:
    """Add ``change`` to the cost of ``root`` and of every node below it (the first ``count`` nodes)."""
    stack = [root]
    while stack:
        node = stack.pop()
        cost[node] += change
        stack.extend(int(child) for child in np.nonzero(parent[:count] == node)[0])
