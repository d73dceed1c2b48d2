"""Report figures on voxel maps: the floors side by side, a path placed on them."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from envs import load_map
from envs.planning import fewest_turn_shortest_path
from harness.reports.report import _map_image, plot_paths


def test_the_floors_lie_side_by_side_with_a_gap_column():
    grid = load_map("m1-3d")
    image, place = _map_image(grid)
    assert image.shape == (7, 3 * 7 + 2)
    assert (image[:, 7] == 1.0).all() and (image[:, 15] == 1.0).all()  # the gaps
    assert np.array_equal(image[:, 8:15] == 0.15, grid.obstacles[1])
    assert place((0, 0, 0)) == (0, 0) and place((2, 6, 6)) == (6, 22) and place((1, 3, 2)) == (3, 10)


def test_plot_paths_draws_a_voxel_path():
    grid = load_map("m2-3d")
    path = [list(cell) for cell in fewest_turn_shortest_path(grid)]
    fig, ax = plt.subplots()
    plot_paths(ax, grid, [path, None], "M2-3D")
    planner, learned = ax.lines[0], ax.lines[1]
    assert list(planner.get_xdata()[:2]) == [0, 1] and planner.get_ydata()[-1] == 4
    assert planner.get_xdata()[-1] == 2 * 6 + 4  # the goal (2, 4, 4): floor 2, column 4
    assert len(learned.get_xdata()) == 25
    plt.close(fig)
