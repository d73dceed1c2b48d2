"""Exact 2-D geometry of a disc among the axis-aligned unit cells of a grid map.

Frame: ``x`` is the column axis and ``y`` the row axis, in cells; cell ``(row, col)`` is the square
``[col, col + 1] x [row, row + 1]``, so its centre is ``(col + 0.5, row + 0.5)``. Angles are in radians from
``+x`` towards ``+y`` (on screen: from east towards south, clockwise). A disc of radius ``r`` touches an obstacle
when its centre is closer than ``r`` to the cell's square, and the border when its centre leaves
``[r, width - r] x [r, height - r]``.

Every test here is exact for straight segments: a disc moved along a segment touches a square somewhere on the
way if and only if the segment's distance to the square is below ``r``, however long the segment.
"""

from __future__ import annotations

import numpy as np

from envs.gridmap import Cell, GridMap

#: Slack of the exact tests, in cells: a tangent path touching an inflated obstacle is still free.
EPS = 1e-9


def cell_centre(cell: Cell) -> np.ndarray:
    """The centre ``(x, y)`` of cell ``(row, col)``."""
    return np.array([cell[1] + 0.5, cell[0] + 0.5])


def obstacle_boxes(grid: GridMap) -> np.ndarray:
    """The obstacle cells as boxes, shape (n, 4): ``x_lo, y_lo, x_hi, y_hi`` each."""
    rows, cols = np.nonzero(grid.obstacles)
    return np.stack([cols, rows, cols + 1, rows + 1], axis=1).astype(float)


def boxes_near(boxes: np.ndarray, points: np.ndarray, margin: float) -> np.ndarray:
    """The boxes that meet the bounding box of ``points`` (k, 2) grown by ``margin``: the only ones a disc of
    radius ``margin`` moved among those points, or a ray of length ``margin`` from them, can touch."""
    low, high = points.min(axis=0) - margin, points.max(axis=0) + margin
    keep = (boxes[:, 2] >= low[0]) & (boxes[:, 0] <= high[0]) & (boxes[:, 3] >= low[1]) & (boxes[:, 1] <= high[1])
    return boxes[keep]


def point_box_distance(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance of every point (..., 2) to every box (n, 4), shape (..., n); 0 inside a box."""
    px, py = points[..., 0:1], points[..., 1:2]
    dx = np.maximum(np.maximum(boxes[:, 0] - px, px - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - py, py - boxes[:, 3]), 0.0)
    return np.hypot(dx, dy)


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points (..., k, 2) to segments ``a -> b`` (..., 1, 2) broadcast together, shape (..., k)."""
    ab = b - a
    length2 = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    t = np.clip(np.sum((points - a) * ab, axis=-1) / length2, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.hypot(*np.moveaxis(points - closest, -1, 0))


def segments_cross_boxes(a: np.ndarray, b: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """True where segment ``a[i] -> b[i]`` (m, 2) meets box ``j`` (n, 4) (Liang-Barsky clipping), shape (m, n)."""
    d = (b - a)[:, None, :]
    origin = a[:, None, :]
    lo, hi = boxes[None, :, :2], boxes[None, :, 2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / d, (hi - origin) / d
    parallel = d == 0
    inside = (origin >= lo) & (origin <= hi)
    t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    enter = np.maximum(t_near.max(axis=-1), 0.0)
    leave = np.minimum(t_far.min(axis=-1), 1.0)
    return enter <= leave


def segment_box_distance(a: np.ndarray, b: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Exact distance of segment ``a[i] -> b[i]`` (m, 2) to box ``j`` (n, 4), shape (m, n).

    Two disjoint convex polygons are nearest at a vertex of one of them, so the distance is the least of the
    segment's endpoints to the box and the box's corners to the segment, or 0 where they cross.
    """
    if len(boxes) == 0:
        return np.full((len(a), 0), np.inf)
    ends = np.minimum(point_box_distance(a, boxes), point_box_distance(b, boxes))
    corners = np.stack([boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [0, 3]], boxes[:, [2, 3]]], axis=1)
    flat = corners.reshape(1, -1, 2)  # (1, 4n, 2) against every segment
    to_corners = point_segment_distance(flat, a[:, None, :], b[:, None, :]).reshape(len(a), -1, 4).min(axis=-1)
    distance = np.minimum(ends, to_corners)
    return np.where(segments_cross_boxes(a, b, boxes), 0.0, distance)


def segments_free(a: np.ndarray, b: np.ndarray, boxes: np.ndarray, radius: float, size: tuple[float, float],
                  slack: float = EPS) -> np.ndarray:
    """True where a disc of ``radius`` moved along ``a[i] -> b[i]`` touches neither a box nor the border of the
    ``size = (width, height)`` map, shape (m,). ``slack`` lets a disc graze an obstacle (tangent paths)."""
    low, high = radius - slack, np.asarray(size, dtype=float) - radius + slack
    inside = np.all((a >= low) & (a <= high) & (b >= low) & (b <= high), axis=-1)  # the free box is convex
    if len(boxes) == 0:
        return inside
    return inside & np.all(segment_box_distance(a, b, boxes) >= radius - slack, axis=-1)


def ray_lengths(origin: np.ndarray, angles: np.ndarray, boxes: np.ndarray, size: tuple[float, float],
                max_range: float) -> np.ndarray:
    """Distance from ``origin`` along each angle to the first obstacle square or the map border, at most
    ``max_range``, shape (len(angles),) (slab intersection; a ray along an obstacle's edge touches it)."""
    d = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)  # an axis-parallel ray: a huge finite slope, no NaN
    exits = ((np.where(inv > 0, np.asarray(size, dtype=float), 0.0) - origin) * inv).min(axis=-1)  # the border
    best = np.minimum(exits, max_range)
    if len(boxes):
        t1 = (boxes[None, :, :2] - origin) * inv[:, None, :]
        t2 = (boxes[None, :, 2:] - origin) * inv[:, None, :]
        t_near = np.minimum(t1, t2).max(axis=-1)
        t_far = np.maximum(t1, t2).min(axis=-1)
        hit = (t_near <= t_far) & (t_far >= 0)
        best = np.minimum(best, np.where(hit, np.maximum(t_near, 0.0), np.inf).min(axis=-1))
    return best


def convex_corners(grid: GridMap) -> tuple[np.ndarray, np.ndarray]:
    """The convex corners of the obstacles (the border's outside counting as obstacle): grid vertices with exactly
    one obstacle among their four cells. Returns their points (k, 2) and, for each, the unit-sign direction
    ``(sx, sy)`` of the free quadrant diagonally opposite that obstacle, where a disc's centre wraps the corner."""
    padded = np.pad(grid.obstacles, 1, constant_values=True)
    points, signs = [], []
    for y in range(grid.height + 1):
        for x in range(grid.width + 1):
            quad = padded[y:y + 2, x:x + 2]  # cells (y-1, x-1), (y-1, x), (y, x-1), (y, x) of the map
            if quad.sum() != 1:
                continue
            row, col = np.argwhere(quad)[0]
            points.append((x, y))
            signs.append((1 if col == 0 else -1, 1 if row == 0 else -1))
    return np.array(points, dtype=float).reshape(-1, 2), np.array(signs, dtype=float).reshape(-1, 2)
