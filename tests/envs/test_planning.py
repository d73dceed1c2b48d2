"""Planners: BFS shortest path, fewest-turn shortest path, turn counting, distances and actions."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from envs import GridMap, builtin_map_path, load_map, parse_map, random_map
from envs.gridmap import MOVES
from envs.planning import (
    count_turns,
    distances_to,
    fewest_turn_shortest_path,
    optimum,
    path_actions,
    shortest_path,
)

OPEN_3X3 = "S..\n...\n..G\n"
SMALL_MAP = "S.#\n...\n#.G\n"


def walled_off_grid() -> GridMap:
    """A 3x3 grid whose middle column is a wall: G cannot be reached (parse_map would reject it)."""
    obstacles = np.zeros((3, 3), dtype=bool)
    obstacles[:, 1] = True
    return GridMap(obstacles=obstacles, start=(0, 0), goal=(2, 2))


def assert_valid_path(grid: GridMap, path: list[tuple[int, int]]) -> None:
    """``path`` runs from S to G over free cells, one 4-adjacent move at a time."""
    assert path[0] == grid.start
    assert path[-1] == grid.goal
    for cell in path:
        assert grid.is_free(cell), f"{cell} is not free"
    for (r0, c0), (r1, c1) in itertools.pairwise(path):
        assert abs(r1 - r0) + abs(c1 - c0) == 1, f"{(r0, c0)} -> {(r1, c1)} is not one move"


def all_shortest_paths(grid: GridMap) -> list[list[tuple[int, int]]]:
    """Every shortest S-to-G path, by depth-first search down the BFS-distance layers."""
    dist = distances_to(grid)
    paths: list[list[tuple[int, int]]] = []

    def extend(path: list[tuple[int, int]]) -> None:
        cell = path[-1]
        if cell == grid.goal:
            paths.append(list(path))
            return
        for _, nxt in grid.neighbours(cell):
            if dist[nxt] == dist[cell] - 1:
                path.append(nxt)
                extend(path)
                path.pop()

    if dist[grid.start] >= 0:
        extend([grid.start])
    return paths


# --- shortest_path ----------------------------------------------------------------------------------


def test_shortest_path_accepts_path_text_name_and_gridmap(tmp_path):
    text = builtin_map_path("m1").read_text(encoding="utf-8")
    file = tmp_path / "copy.txt"
    file.write_text(text, encoding="utf-8")
    expected = shortest_path("m1")
    for spec in (builtin_map_path("m1"), str(file), Path(file), text, load_map("m1")):
        assert shortest_path(spec) == expected


@pytest.mark.parametrize(("name", "steps"), [("m1", 16), ("m2", 20)])
def test_shortest_path_runs_s_to_g_inclusive_over_free_cells(name, steps):
    grid = load_map(name)
    path = shortest_path(grid)
    assert len(path) == steps + 1
    assert_valid_path(grid, path)


def test_shortest_path_breaks_ties_by_action_order():
    # From each cell the first move in the order up, down, left, right that gets closer is taken.
    assert shortest_path(OPEN_3X3) == [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2)]


def test_shortest_path_is_none_when_goal_is_unreachable():
    assert shortest_path(walled_off_grid()) is None


def test_shortest_path_of_adjacent_start_and_goal_is_one_step():
    assert shortest_path("SG") == [(0, 0), (0, 1)]


# --- fewest_turn_shortest_path --------------------------------------------------------------------


def test_fewest_turn_shortest_path_is_none_when_goal_is_unreachable():
    assert fewest_turn_shortest_path(walled_off_grid()) is None


@pytest.mark.parametrize(("name", "steps", "turns"), [("m1", 16, 2), ("m2", 20, 6)])
def test_fewest_turn_shortest_path_on_builtin_maps_matches_brute_force(name, steps, turns):
    grid = load_map(name)
    path = fewest_turn_shortest_path(grid)
    assert_valid_path(grid, path)
    assert len(path) - 1 == steps
    assert count_turns(path) == turns
    assert min(count_turns(p) for p in all_shortest_paths(grid)) == turns


def test_m1_fewest_turn_path_goes_right_down_the_middle_street_then_right():
    path = fewest_turn_shortest_path("m1")
    assert path_actions(path) == [3] * 4 + [1] * 8 + [3] * 4


def test_fewest_turn_shortest_path_on_open_grid_has_one_turn():
    path = fewest_turn_shortest_path(OPEN_3X3)
    assert len(path) - 1 == 4
    assert count_turns(path) == 1


def test_fewest_turn_shortest_path_has_minimal_turns_on_random_maps():
    checked = 0
    for size, density, seed in itertools.product((4, 5, 6, 7), (0.15, 0.3), range(8)):
        grid = random_map(size, size + 1, density, seed=seed)
        candidates = all_shortest_paths(grid)
        path = fewest_turn_shortest_path(grid)
        assert_valid_path(grid, path)
        assert path in candidates, f"{grid.source}: not a shortest path"
        assert count_turns(path) == min(count_turns(p) for p in candidates), grid.source
        checked += 1
    assert checked == 64


# --- count_turns ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("path", "turns"),
    [
        ([], 0),
        ([(0, 0)], 0),
        ([(0, 0), (0, 1)], 0),
        ([(0, 0), (0, 1), (0, 2), (0, 3)], 0),  # straight
        ([(0, 0), (1, 0), (2, 0)], 0),  # straight down
        ([(0, 0), (0, 1), (0, 2), (1, 2), (2, 2)], 1),  # L
        ([(0, 0), (0, 1), (1, 1), (1, 2), (2, 2)], 3),  # staircase
        ([(0, 0), (0, 1), (1, 1), (1, 0)], 2),  # U
        ([(0, 0), (0, 1), (0, 0)], 1),  # reversal
        ([(0, 0), (0, 1), (0, 0), (0, 1)], 2),  # two reversals
        ([(0, 0), (0, 1), (0, 1), (0, 2)], 0),  # repeated cell mid-straight
        ([(0, 0), (0, 0), (0, 0), (0, 1)], 0),  # repeated start
        ([(0, 0), (0, 1), (0, 1), (0, 1), (1, 1)], 1),  # repeated cell at the corner
        ([(2, 2), (2, 2)], 0),  # never moved
    ],
)
def test_count_turns_on_hand_made_paths(path, turns):
    assert count_turns(path) == turns


def test_count_turns_accepts_a_tuple():
    assert count_turns(((0, 0), (0, 1), (1, 1))) == 1


# --- distances_to -----------------------------------------------------------------------------------


def test_distances_to_goal_on_small_map():
    dist = distances_to(parse_map(SMALL_MAP))
    assert dist.dtype == np.int64
    np.testing.assert_array_equal(dist, [[4, 3, -1], [3, 2, 1], [-1, 1, 0]])


def test_distances_to_a_given_target():
    dist = distances_to(parse_map(SMALL_MAP), target=(0, 0))
    np.testing.assert_array_equal(dist, [[0, 1, -1], [1, 2, 3], [-1, 3, 4]])


def test_distances_are_minus_one_in_a_walled_off_pocket():
    grid = parse_map("S..#.\n...##\n....G\n")  # (0, 4) is free but enclosed
    dist = distances_to(grid)
    assert dist[0, 4] == -1
    assert dist[grid.start] == 6


@pytest.mark.parametrize(("name", "steps"), [("m1", 16), ("m2", 20)])
def test_distances_to_on_builtin_maps(name, steps):
    grid = load_map(name)
    dist = distances_to(grid)
    assert dist[grid.start] == steps
    assert dist[grid.goal] == 0
    assert (dist[grid.obstacles] == -1).all()
    assert distances_to(grid, target=grid.start)[grid.goal] == steps


# --- optimum and path_actions ---------------------------------------------------------------------


def test_optimum_of_builtin_maps():
    assert optimum("m1") == {"path_length": 16, "turns": 2}
    assert optimum("m2") == {"path_length": 20, "turns": 6}


def test_optimum_raises_value_error_when_goal_is_unreachable():
    with pytest.raises(ValueError, match="unreachable"):
        optimum(walled_off_grid())


def test_path_actions_follow_moves_in_action_order():
    path = [(1, 1), (0, 1), (0, 0), (0, 1), (1, 1)]
    assert path_actions(path) == [0, 2, 3, 1]


def test_path_actions_of_a_single_cell_is_empty():
    assert path_actions([(3, 3)]) == []
    assert path_actions([]) == []


def test_path_actions_replay_the_path():
    path = fewest_turn_shortest_path("m2")
    cell = path[0]
    replay = [cell]
    for action in path_actions(path):
        cell = (cell[0] + MOVES[action][0], cell[1] + MOVES[action][1])
        replay.append(cell)
    assert replay == path
