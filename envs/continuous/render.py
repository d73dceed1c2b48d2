"""``rgb_array`` images of the continuous world: the map, the trajectory, the robot's disc and its heading."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from envs.gridmap import GridMap

COLOURS = {"free": (255, 255, 255), "obstacle": (40, 40, 40), "goal": (46, 160, 67), "robot": (31, 119, 180),
           "heading": (214, 39, 40), "trajectory": (255, 127, 14), "grid": (220, 220, 220)}


def draw_world(grid: GridMap, pose: np.ndarray, radius: float, trajectory: Sequence[tuple[float, float]],
               cell_pixels: int) -> np.ndarray:
    """An (height * cell_pixels, width * cell_pixels, 3) uint8 image; cells as in `GridNavEnv`'s images."""
    colours = np.empty((*grid.shape, 3), dtype=np.uint8)
    colours[:] = COLOURS["free"]
    colours[grid.obstacles] = COLOURS["obstacle"]
    colours[grid.goal] = COLOURS["goal"]
    image = np.repeat(np.repeat(colours, cell_pixels, axis=0), cell_pixels, axis=1)
    image[::cell_pixels, :] = COLOURS["grid"]
    image[:, ::cell_pixels] = COLOURS["grid"]
    scale = float(cell_pixels)
    points = np.asarray(trajectory, dtype=float).reshape(-1, 2)
    for a, b in itertools.pairwise(points):
        _line(image, a * scale, b * scale, COLOURS["trajectory"])
    rows, cols = np.ogrid[: image.shape[0], : image.shape[1]]
    centre = pose[:2] * scale
    disc = (cols + 0.5 - centre[0]) ** 2 + (rows + 0.5 - centre[1]) ** 2 <= (radius * scale) ** 2
    image[disc] = COLOURS["robot"]
    tip = centre + radius * scale * np.array([np.cos(pose[2]), np.sin(pose[2])])
    _line(image, centre, tip, COLOURS["heading"])
    return image


def _line(image: np.ndarray, a: np.ndarray, b: np.ndarray, colour: tuple[int, int, int]) -> None:
    """Paint the pixels on segment ``a -> b`` (pixel coordinates x, y)."""
    n = max(2, int(np.ceil(np.hypot(*(b - a)))) + 1)
    xs = np.linspace(a[0], b[0], n).astype(int).clip(0, image.shape[1] - 1)
    ys = np.linspace(a[1], b[1], n).astype(int).clip(0, image.shape[0] - 1)
    image[ys, xs] = colour
