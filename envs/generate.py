"""Procedural maps: random obstacle fields that are always solvable."""

from __future__ import annotations

import numpy as np

from envs.gridmap import MAX_MAP_CELLS, GridMap, reachable


def random_map(height: int, width: int, density: float = 0.25, seed: int | None = None,
               max_tries: int = 1000) -> GridMap:
    """A random solvable map with S at the top-left and G at the bottom-right.

    At most `envs.gridmap.MAX_MAP_CELLS` cells.
    Each cell other than S and G is an obstacle with probability ``density`` (0 <= density < 1).
    Draws are repeated from one ``numpy`` generator seeded by ``seed`` until G is reachable from S,
    so the same arguments always give the same map.
    """
    if height < 2 or width < 2:
        raise ValueError(f"random_map needs at least 2x2 cells, got {height}x{width}")
    if height * width > MAX_MAP_CELLS:
        raise ValueError(f"{height}x{width} = {height * width} cells; at most {MAX_MAP_CELLS} are allowed")
    if not 0.0 <= density < 1.0:
        raise ValueError(f"density must be in [0, 1), got {density}")
    rng = np.random.default_rng(seed)
    start, goal = (0, 0), (height - 1, width - 1)
    for _ in range(max_tries):
        obstacles = rng.random((height, width)) < density
        obstacles[start] = obstacles[goal] = False
        if reachable(obstacles, start, goal):
            return GridMap(obstacles=obstacles, start=start, goal=goal,
                           source=f"random_map({height}, {width}, {density}, seed={seed})")
    raise ValueError(f"no solvable {height}x{width} map at density {density} in {max_tries} draws")
