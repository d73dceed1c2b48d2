"""The grid-navigation environment in three dimensions: a robot (a drone) in a voxel world."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from envs.gridmap import GridMap, MapError
from envs.gridnav import _COLOURS, GridNavEnv
from envs.world3d.voxels import RANDOM_DRAW_3D, random_voxels

ACTION_NAMES_3D = ("up", "down", "left", "right", "rise", "descend")
#: Pixels between two floors side by side in ``rgb_array`` images.
FLOOR_GAP = 1
#: RGB of the cells the robot went through in this episode (``rgb_array``).
PATH_RGB = (158, 202, 225)


class GridNav3DEnv(GridNavEnv):
    """A robot in a voxel world of several floors, moving one cell at a time towards a target.

    The flat `GridNavEnv` on a voxel map (`envs.world3d.voxels`), with the same options, rewards and collision
    rule; what differs is listed here.

    ## Action Space
    ``Discrete(6)``: 0 up (row - 1), 1 down (row + 1), 2 left (col - 1), 3 right (col + 1), 4 rise (floor + 1),
    5 descend (floor - 1) (`envs.gridmap.MOVES_3D`).

    ## Observation Space
    ``Box(-1, 1, (floors, height, width), float32)``: the voxel grid with the flat env's cell codes (the paper's
    net flattens it); ``encoding="onehot"`` gives ``(3, floors, height, width)`` (4 planes with movers),
    ``observe_heading=True`` one more plane (heading (action + 1) / 6 at the robot's cell), and
    ``view={"radius": r}`` the (2r+1)^3 cube around the robot plus three planes of the goal's floor, row and
    column offset.

    ## Rewards, termination, info
    As `GridNavEnv`: +1 at the goal, -1 on a collision (a wall, the map's border, a mover, a swap with one),
    ``on_collision`` ``"terminate"`` or ``"stay"``. A turn is a move in another direction than the previous one
    (a floor change after a move on the floor is one). ``info["position"]`` is (floor, row, col).

    ## Registered Configurations
    - ``GridNav3D-M1-v0``: the M1-like block layout over floors (``envs/maps/m1-3d.txt``).
    - ``GridNav3D-M2-v0``: the M2-like narrow 3-D corridor (``envs/maps/m2-3d.txt``).
    - ``GridNav3D-v0``: any voxel map through ``map=`` (a file, map text, ``random:FxHxW:DENSITY:SEED`` or, drawn
      afresh at each reset, ``random:FxHxW:DENSITY``); the M1-like map by default.
    With ``n_movers=2`` the two built-in maps' movers patrol the lines written in their files.

    ``rgb_array`` images show the floors side by side, floor 0 on the left, with the robot, the goal, the movers
    and the cells the robot went through in this episode; ``ansi`` the floors side by side in text.
    """

    _RANDOM_DRAW = RANDOM_DRAW_3D

    def __init__(self, map: GridMap | str | Path = "m1-3d", **kwargs: Any) -> None:  # noqa: A002 - gymnasium.make's keyword
        if isinstance(map, str) and map.startswith("random:") and map.count("x") != 2:
            raise MapError(f"{map}: a random voxel map is written random:FLOORSxHEIGHTxWIDTH:DENSITY (drawn at each "
                           "reset) or random:FLOORSxHEIGHTxWIDTH:DENSITY:SEED, e.g. random:3x7x7:0.25:1.")
        super().__init__(map=map, **kwargs)
        if self.grid.obstacles.ndim != 3:
            raise MapError(f"{self.grid.source}: not a voxel map (floors separated by '---' lines); the flat "
                           "maps are GridNav-v0's.")
        self._trail: list[tuple[int, ...]] = [self.grid.start]

    def goal_distance(self, cell: tuple[int, ...]) -> float:
        """The Manhattan distance from ``cell`` to the goal over the greatest one on this map (floors + height +
        width - 3): the potential of the shaping aid (`envs.wrappers.PotentialShaping`), 0 at the goal, 1 at
        the far corner."""
        far = max(1, sum(self.grid.shape) - 3)
        return sum(abs(c - g) for c, g in zip(cell, self.grid.goal, strict=True)) / far

    def _random_map(self, seed: int) -> GridMap:
        return random_voxels(*self.map_draw, seed=seed)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        self._trail = [self.grid.start]
        observation, info = super().reset(seed=seed, options=options)
        self._trail = [self.position]
        return observation, info

    def _target(self, action: int) -> tuple[tuple[int, ...], bool]:
        """The voxel ``action`` leads to from the current one, and whether it is an obstacle or off the map."""
        target = tuple(p + d for p, d in zip(self.position, self.grid.moves[action], strict=True))
        return target, not self.grid.is_free(target)

    def _move(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        """`GridNavEnv._move` in 3-D, the path drawn (`draw_path`) keeping every voxel entered."""
        result = super()._move(action)
        if not result[4]["collision"]:
            self._trail.append(self.position)
        return result

    def action_masks(self) -> np.ndarray:
        """Bool array of the 6 actions, as `GridNavEnv.action_masks`."""
        cells = [tuple(p + d for p, d in zip(self.position, move, strict=True)) for move in self.grid.moves]
        free = np.array([self.grid.is_free(cell) for cell in cells])
        if not self.n_movers:
            return free
        clear = free & np.array([cell not in self.movers.cells for cell in cells])
        return clear if clear.any() else free

    def draw_path(self, path: list[tuple[int, ...]], movers: list[tuple[int, ...]] = ()) -> np.ndarray:
        """The ``rgb_array`` image of the robot at the end of ``path``, having gone through its cells, with
        movers on ``movers`` (``harness play``'s frames)."""
        self.position, self._trail = tuple(path[-1]), [tuple(cell) for cell in path]
        image = self._render_rgb()
        px = self.cell_pixels
        for floor, row, col in movers:
            left = (floor * (self.grid.width + FLOOR_GAP) + col) * px
            image[row * px + 1:(row + 1) * px, left + 1:left + px] = _COLOURS["mover"]
        return image

    def _render_text(self) -> str:
        """The floors side by side, floor 0 on the left, two spaces apart: A robot, M mover, G goal."""
        movers = set(self.movers.cells) if self.n_movers else set()
        lines = []
        for r in range(self.grid.height):
            floors = []
            for f in range(self.grid.floors):
                row = []
                for c in range(self.grid.width):
                    cell = (f, r, c)
                    row.append("A" if cell == self.position else "M" if cell in movers
                               else "G" if cell == self.grid.goal else "#" if self.grid.obstacles[cell] else ".")
                floors.append("".join(row))
            lines.append("  ".join(floors))
        return "\n".join(lines) + "\n"

    def _render_rgb(self) -> np.ndarray:
        """The floors side by side (floor 0 on the left, `FLOOR_GAP` cells of gap): walls, the path so far, the
        goal, the movers and the robot, each cell ``cell_pixels`` wide."""
        floors, height, width = self.grid.shape
        colours = np.empty((floors, height, width, 3), dtype=np.uint8)
        colours[:] = _COLOURS["free"]
        colours[self.grid.obstacles] = _COLOURS["obstacle"]
        for cell in self._trail:
            colours[cell] = PATH_RGB
        colours[self.grid.goal] = _COLOURS["goal"]
        for mover in self.movers.cells if self.n_movers else ():
            colours[tuple(mover)] = _COLOURS["mover"]
        colours[self.position] = _COLOURS["agent"]
        px = self.cell_pixels
        tiles = []
        for f in range(floors):
            tile = np.repeat(np.repeat(colours[f], px, axis=0), px, axis=1)
            tile[::px, :] = _COLOURS["grid"]
            tile[:, ::px] = _COLOURS["grid"]
            tiles.append(tile)
            if f < floors - 1:
                tiles.append(np.full((height * px, FLOOR_GAP * px, 3), 255, dtype=np.uint8))
        return np.concatenate(tiles, axis=1)
