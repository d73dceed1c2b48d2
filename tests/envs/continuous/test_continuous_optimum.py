"""The disc's exact shortest path on small maps whose answer is worked out by hand, and on M1/M2."""

from __future__ import annotations

import numpy as np
import pytest

from envs import load_map, parse_map
from envs.continuous.geometry import segments_free
from envs.continuous.optimum import UnreachableError, shortest_path
from envs.planning import shortest_path as grid_shortest_path


def test_an_empty_map_is_the_straight_line() -> None:
    optimum = shortest_path(parse_map("S..\n...\n..G"), radius=0.25)
    assert optimum.length == pytest.approx(np.sqrt(8))
    np.testing.assert_allclose(optimum.waypoints, [[0.5, 0.5], [2.5, 2.5]])


@pytest.mark.parametrize("radius", [0.1, 0.25, 0.4])
def test_one_square_is_wrapped_by_two_tangents_and_an_arc(radius: float) -> None:
    # S (0.5, 0.5) and G (2.5, 2.5) both lie sqrt(2.5) from the corner (2, 1) of the square [1, 2] x [1, 2]; the
    # angle S-corner-G is acos(-0.6); the path wraps the corner's free side between the two tangent points.
    d = np.sqrt(2.5)
    arc = 2 * np.pi - np.arccos(-0.6) - 2 * np.arccos(radius / d)
    expected = 2 * np.sqrt(d**2 - radius**2) + radius * arc
    assert shortest_path(parse_map("S..\n.#.\n..G"), radius).length == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("name", ["m1", "m2"])
def test_the_paper_maps_lie_between_the_straight_line_and_the_grid_path(name: str) -> None:
    grid = load_map(name)
    optimum = shortest_path(grid, radius=0.25)
    straight = np.hypot(grid.goal[0] - grid.start[0], grid.goal[1] - grid.start[1])
    assert straight < optimum.length < len(grid_shortest_path(grid)) - 1
    # Every waypoint is a pose of the disc touching no obstacle (grazing allowed).
    boxes = np.array([[c, r, c + 1, r + 1] for r, c in zip(*np.nonzero(grid.obstacles), strict=True)], float)
    points = optimum.waypoints
    assert segments_free(points, points, boxes, 0.25, (grid.width, grid.height), slack=1e-6).all()


def test_a_wider_robot_takes_a_longer_way() -> None:
    grid = load_map("m1")
    assert shortest_path(grid, 0.1).length < shortest_path(grid, 0.25).length < shortest_path(grid, 0.45).length


def test_a_robot_too_wide_for_the_start_is_refused_with_a_reason() -> None:
    with pytest.raises(UnreachableError, match="does not fit at S's centre"):
        shortest_path(parse_map("S..\n...\n..G"), radius=0.6)
