"""RRT* on the continuous maps: finds a path within its budget, never beats the exact optimum, nears it with
more samples, and is a function of its seed."""

from __future__ import annotations

import numpy as np
import pytest

from envs import load_map
from envs.continuous.geometry import obstacle_boxes, segments_free
from envs.continuous.optimum import shortest_path
from envs.continuous.rrt_star import rrt_star

RADIUS = 0.25


@pytest.mark.parametrize(("name", "tolerance"), [("m1", 1.05), ("m2", 1.10)])
def test_finds_a_free_path_no_shorter_than_the_optimum_and_near_it(name: str, tolerance: float) -> None:
    grid = load_map(name)
    optimum = shortest_path(grid, RADIUS).length
    result = rrt_star(grid, RADIUS, samples=3000, seed=0)
    assert result.success and optimum - 1e-9 <= result.length <= tolerance * optimum
    path = result.path
    np.testing.assert_allclose(path[[0, -1]], [[0.5, 0.5], [grid.width - 0.5, grid.height - 0.5]])
    assert segments_free(path[:-1], path[1:], obstacle_boxes(grid), RADIUS, (grid.width, grid.height)).all()
    assert result.length == pytest.approx(np.sum(np.hypot(*np.diff(path, axis=0).T)))


def test_a_tiny_budget_may_find_nothing_and_says_so() -> None:
    result = rrt_star(load_map("m2"), RADIUS, samples=50, seed=0)
    assert not result.success and result.path is None and result.length == np.inf


def test_the_same_seed_gives_the_same_path_and_another_seed_another() -> None:
    grid = load_map("m1")
    first, again, other = (rrt_star(grid, RADIUS, samples=600, seed=s) for s in (3, 3, 4))
    np.testing.assert_array_equal(first.path, again.path)
    assert first.length != other.length
