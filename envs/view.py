"""Partial observation: the robot's egocentric window and the goal's offset (``view={"radius": r}``).

The window is the (2r+1)x(2r+1) square of the full observation centred on the robot, every plane cropped alike;
cells outside the map read as obstacles (each plane's obstacle value, `pad_values`). Two planes follow, constant
over the window: the goal's row and column offset from the robot, (goal - robot) / `OFFSET_SCALE`, clipped to
[-1, 1]. On a voxel map the window is the (2r+1)^3 cube around the robot and three offset planes follow (floor,
row, column). A fixed scale (not the map's size) keeps one offset meaning one distance on every map, so a policy
trained on some maps reads others the same way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.gridmap import Cell

#: Cells of offset that read as 1.0 (farther goals clip to +-1; their direction stays exact).
OFFSET_SCALE = 16.0
#: Largest window radius (a 101x101 window).
MAX_RADIUS = 50


def parse_view(view: Any) -> int | None:
    """The window radius of a ``view`` option: None for ``"full"``, r for ``{"radius": r}`` (1 <= r <=
    `MAX_RADIUS`); ValueError otherwise, its message starting with the option's name."""
    if view == "full" or view is None:
        return None
    if isinstance(view, dict) and set(view) == {"radius"}:
        radius = view["radius"]
        if isinstance(radius, int) and not isinstance(radius, bool) and 1 <= radius <= MAX_RADIUS:
            return radius
    raise ValueError(f"view must be 'full' or {{radius: r}} with r a whole number from 1 to {MAX_RADIUS}, "
                     f"got {view!r}")


def egocentric(planes: np.ndarray, pad: np.ndarray, cell: Cell, goal: Cell, radius: int) -> np.ndarray:
    """The window of ``planes`` (P, H, W) around ``cell``, padded per plane with ``pad`` (P,), followed by the
    goal's two offset planes: float32 (P + 2, 2r + 1, 2r + 1)."""
    side = 2 * radius + 1
    n_planes, height, width = planes.shape
    out = np.empty((n_planes + 2, side, side), dtype=np.float32)
    out[:n_planes] = pad[:, None, None]
    row, col = cell
    top, left = row - radius, col - radius
    r0, r1 = max(top, 0), min(row + radius + 1, height)
    c0, c1 = max(left, 0), min(col + radius + 1, width)
    out[:n_planes, r0 - top:r1 - top, c0 - left:c1 - left] = planes[:, r0:r1, c0:c1]
    out[n_planes] = np.clip((goal[0] - row) / OFFSET_SCALE, -1.0, 1.0)
    out[n_planes + 1] = np.clip((goal[1] - col) / OFFSET_SCALE, -1.0, 1.0)
    return out


def egocentric_nd(planes: np.ndarray, pad: np.ndarray, cell: tuple[int, ...], goal: tuple[int, ...],
                  radius: int) -> np.ndarray:
    """`egocentric` on any number of axes: the window of ``planes`` (P, *shape) around ``cell``, padded per plane
    with ``pad`` (P,), followed by one offset plane per axis: float32 (P + axes, 2r + 1, ...)."""
    side = 2 * radius + 1
    n_planes, shape = planes.shape[0], planes.shape[1:]
    out = np.empty((n_planes + len(shape), *(side,) * len(shape)), dtype=np.float32)
    out[:n_planes] = pad.reshape((-1,) + (1,) * len(shape))
    source, target = [slice(None)], [slice(0, n_planes)]
    for centre, size in zip(cell, shape, strict=True):
        low, high = max(centre - radius, 0), min(centre + radius + 1, size)
        source.append(slice(low, high))
        target.append(slice(low - centre + radius, high - centre + radius))
    out[tuple(target)] = planes[tuple(source)]
    for axis, (g, c) in enumerate(zip(goal, cell, strict=True)):
        out[n_planes + axis] = np.clip((g - c) / OFFSET_SCALE, -1.0, 1.0)
    return out
