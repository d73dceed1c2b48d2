"""The shortest collision-free path of a disc from S's centre to G's: the continuous world's optimum.

The disc of radius ``r`` is free where its centre is at least ``r`` from every obstacle square and within
``[r, width - r] x [r, height - r]``. Inflated by ``r``, each square becomes a rounded square whose corners are
quarter circles of radius ``r`` about the square's corners; a shortest path in that free space is made of
straight segments tangent to those quarter circles and arcs along them. Only convex corners of the obstacles
(`geometry.convex_corners`) can be wrapped, and on these maps their circles never overlap (integer corners lie
at least 1 apart and ``2 r < 1``). The tangent graph built here (the visibility graph of the inflated map, with
arcs) holds every such path, so Dijkstra on it gives the exact optimum, up to floating point.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from envs.continuous.geometry import EPS, cell_centre, convex_corners, obstacle_boxes, segments_free
from envs.gridmap import GridMap


class UnreachableError(ValueError):
    """No collision-free path for the disc; the message says why."""


@dataclass(frozen=True)
class Optimum:
    """The shortest path: ``length`` in cells and its ``waypoints`` (k, 2): S's centre, the tangent points where
    it leaves or joins a corner's arc, G's centre (the arcs between them are not sampled)."""

    length: float
    waypoints: np.ndarray


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _on_quarter(points: np.ndarray, centre: np.ndarray, signs: np.ndarray) -> np.ndarray:
    """True where a point of a corner's circle lies on its free quarter (both offsets of the corner's signs)."""
    offset = (points - centre) * signs
    return (offset[..., 0] >= -EPS) & (offset[..., 1] >= -EPS)


def _tangents(centres: np.ndarray, radius: float) -> list[tuple[int, np.ndarray, int, np.ndarray]]:
    """The four common tangents of every pair of equal circles as ``(i, p, j, q)``: from ``p`` on circle ``i`` to
    ``q`` on circle ``j`` (both directions are listed)."""
    out = []
    for i in range(len(centres)):
        for j in range(len(centres)):
            if i == j:
                continue
            delta = centres[j] - centres[i]
            d = float(np.hypot(*delta))
            u = delta / d
            normal = np.array([-u[1], u[0]])
            for side in (1.0, -1.0):  # outer tangents: parallel to the centre line
                out.append((i, centres[i] + side * radius * normal, j, centres[j] + side * radius * normal))
            if d > 2 * radius:  # inner tangents: through the midpoint
                alpha = np.arccos(2 * radius / d)
                for side in (1.0, -1.0):
                    c, s = np.cos(side * alpha), np.sin(side * alpha)
                    rotated = np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])
                    out.append((i, centres[i] + radius * rotated, j, centres[j] - radius * rotated))
    return out


def _point_tangents(point: np.ndarray, centres: np.ndarray, radius: float) -> list[tuple[int, np.ndarray]]:
    """The two tangent points from ``point`` on every circle, as ``(circle, tangent point)``."""
    out = []
    for i, centre in enumerate(centres):
        away = point - centre
        d = float(np.hypot(*away))
        if d <= radius:
            continue
        u, beta = away / d, np.arccos(radius / d)
        for side in (1.0, -1.0):
            c, s = np.cos(side * beta), np.sin(side * beta)
            out.append((i, centre + radius * np.array([c * u[0] - s * u[1], s * u[0] + c * u[1]])))
    return out


def shortest_path(grid: GridMap, radius: float) -> Optimum:
    """The exact shortest collision-free path of a disc of ``radius`` cells from S's centre to G's centre.

    Raises `UnreachableError` (a `ValueError`) when S or G is not free for the disc or no path joins them.
    """
    boxes = obstacle_boxes(grid)
    size = (float(grid.width), float(grid.height))
    start, goal = cell_centre(grid.start), cell_centre(grid.goal)
    for name, point in (("S", start), ("G", goal)):
        if not segments_free(point[None], point[None], boxes, radius, size, slack=0.0)[0]:
            raise UnreachableError(f"a robot of radius {radius:g} does not fit at {name}'s centre")
    corners, signs = convex_corners(grid)
    # Nodes: 0 start, 1 goal, then (tangent point, circle, sense) for every free tangent end; sense +1 when the
    # path turns counter-clockwise (in x, y) about the circle there, -1 clockwise.
    points: list[np.ndarray] = [start, goal]
    node_circle: list[int] = [-1, -1]
    node_sense: list[float] = [0.0, 0.0]
    edges: dict[int, list[tuple[int, float]]] = {0: [], 1: []}

    def add_node(point: np.ndarray, circle: int, sense: float) -> int:
        points.append(point)
        node_circle.append(circle)
        node_sense.append(sense)
        edges[len(points) - 1] = []
        return len(points) - 1

    candidates: list[tuple[int, np.ndarray, int, np.ndarray]] = [(-1, start, -1, goal)]
    candidates += [(-1, start, i, q) for i, q in _point_tangents(start, corners, radius)]
    candidates += [(i, p, -1, goal) for i, p in _point_tangents(goal, corners, radius)]
    candidates += _tangents(corners, radius)
    on_arc = [(i < 0 or _on_quarter(p, corners[i], signs[i])) and (j < 0 or _on_quarter(q, corners[j], signs[j]))
              for i, p, j, q in candidates]
    candidates = [c for c, ok in zip(candidates, on_arc, strict=True) if ok]
    if candidates:
        a = np.array([c[1] for c in candidates])
        b = np.array([c[3] for c in candidates])
        free = segments_free(a, b, boxes, radius, size, slack=1e-7)
        candidates = [c for c, ok in zip(candidates, free, strict=True) if ok]
    for i, p, j, q in candidates:
        direction = q - p
        tail = 0 if i < 0 and np.allclose(p, start) else None
        head = 1 if j < 0 and np.allclose(q, goal) else None
        if tail is None:
            tail = add_node(p, i, float(np.sign(_cross(p - corners[i], direction))))
        if head is None:
            head = add_node(q, j, float(np.sign(_cross(q - corners[j], direction))))
        edges[tail].append((head, float(np.hypot(*direction))))
    _add_arcs(points, node_circle, node_sense, corners, radius, edges)
    return _dijkstra(points, edges, radius, grid)


def _add_arcs(points: list[np.ndarray], node_circle: list[int], node_sense: list[float], corners: np.ndarray,
              radius: float, edges: dict[int, list[tuple[int, float]]]) -> None:
    """Join every tangent end to every other on the same quarter circle and sense that lies ahead of it."""
    by_circle: dict[tuple[int, float], list[int]] = {}
    for node, (circle, sense) in enumerate(zip(node_circle, node_sense, strict=True)):
        if circle >= 0:
            by_circle.setdefault((circle, sense), []).append(node)
    for (circle, sense), nodes in by_circle.items():
        angles = {n: float(np.arctan2(*(points[n] - corners[circle])[::-1])) for n in nodes}
        for n in nodes:
            for m in nodes:
                swept = (angles[m] - angles[n]) % (2 * np.pi) if sense > 0 else (angles[n] - angles[m]) % (2 * np.pi)
                if swept > 2 * np.pi - 1e-9:
                    swept = 0.0
                if n != m and swept <= np.pi / 2 + 1e-9:  # within the quarter, the way the path turns
                    edges[n].append((m, radius * swept))


def _dijkstra(points: list[np.ndarray], edges: dict[int, list[tuple[int, float]]], radius: float,
              grid: GridMap) -> Optimum:
    best = {0: 0.0}
    parent: dict[int, int] = {}
    queue = [(0.0, 0)]
    while queue:
        cost, node = heapq.heappop(queue)
        if node == 1:
            break
        if cost > best.get(node, np.inf):
            continue
        for nxt, length in edges[node]:
            if cost + length < best.get(nxt, np.inf) - 1e-12:
                best[nxt] = cost + length
                parent[nxt] = node
                heapq.heappush(queue, (cost + length, nxt))
    if 1 not in best:
        raise UnreachableError(f"no collision-free path joins S and G for a robot of radius {radius:g} on "
                               f"{grid.source}")
    path = [1]
    while path[-1] != 0:
        path.append(parent[path[-1]])
    return Optimum(length=best[1], waypoints=np.array([points[n] for n in reversed(path)]))
