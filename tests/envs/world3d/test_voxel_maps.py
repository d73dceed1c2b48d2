"""Voxel maps: the format (floors in one file), its one-line errors, the built-in M1-3D and M2-3D with the
figures their comments state, random voxel maps, and the planners on them."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np
import pytest

from envs import MapError, builtin_map_path, load_map
from envs.gridmap import MAX_MAP_CELLS
from envs.movers import file_patrols, patrol_schedule
from envs.planning import (
    count_turns,
    distances_to,
    fewest_turn_shortest_path,
    path_actions,
    shortest_path,
    space_time_path,
)
from envs.world3d import random_voxels

TWO_FLOORS = "S.#\n#..\n---\n#.G\n...\n"


def load_error(tmp_path: Path, text: str) -> str:
    path = tmp_path / "world.txt"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(MapError) as caught:
        load_map(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    return message


def all_shortest_paths(grid) -> list[list[tuple[int, ...]]]:
    """Every shortest S-to-G path, down the BFS-distance layers (brute force for the turn figures)."""
    dist = distances_to(grid)
    paths: list[list[tuple[int, ...]]] = []

    def extend(path: list[tuple[int, ...]]) -> None:
        if path[-1] == grid.goal:
            paths.append(list(path))
            return
        for _, nxt in grid.neighbours(path[-1]):
            if dist[nxt] == dist[path[-1]] - 1:
                extend([*path, nxt])

    extend([grid.start])
    return paths


def stated(name: str) -> dict[str, int]:
    """The figures a built-in voxel map's comments state: steps and turns without movers, and with its movers."""
    text = builtin_map_path(name).read_text(encoding="utf-8")
    comments = " ".join(line.lstrip("; ") for line in text.splitlines() if line.startswith(";"))
    static = re.search(r"Shortest path: (\d+) steps; fewest turns on a shortest path: (\d+)", comments)
    moving = re.search(r"shortest collision-free path: (\d+) steps, (\d+) turns", comments)
    return {"steps": int(static[1]), "turns": int(static[2]), "moving_steps": int(moving[1]),
            "moving_turns": int(moving[2])}


# --- the format -----------------------------------------------------------------------------------------------


def test_floors_stack_in_file_order_with_start_and_goal_on_any_floor():
    grid = load_map(TWO_FLOORS)
    assert grid.shape == (2, 2, 3)
    assert (grid.start, grid.goal) == ((0, 0, 0), (1, 0, 2))
    assert grid.obstacles[0].tolist() == [[False, False, True], [True, False, False]]
    assert grid.floors == 2 and (grid.height, grid.width) == (2, 3)


def test_to_text_round_trips():
    grid = load_map(TWO_FLOORS)
    again = load_map(grid.to_text())
    assert np.array_equal(again.obstacles, grid.obstacles) and (again.start, again.goal) == (grid.start, grid.goal)


def test_comments_and_blank_lines_are_ignored_around_floors(tmp_path):
    path = tmp_path / "w.txt"
    path.write_text("; a comment\nS.#\n\n#..\n---\n; floor 1\n#.G\n...\n", encoding="utf-8")
    assert load_map(path).shape == (2, 2, 3)


@pytest.mark.parametrize(("text", "expected"), [
    ("S.#\n#..\n---\n#.G\n", "line 3: floor 1 has 1 rows but floor 0 has 2; every floor has the same size."),
    ("S.#\n#..\n---\n#.G\n..\n", "line 5: row has 2 cells but the first row has 3."),
    ("S.#\n#..\n---\n---\n#.G\n...\n", "line 4: floor 1 has no rows before this '---'."),
    ("S.#\n#..\n---\n", "line 3: floor 1 after this '---' has no rows."),
    ("S.#\n#.x\n---\n#.G\n...\n", "line 2, column 3: unknown character 'x'"),
    ("S.#\n#..\n---\n#.S\n...\n", "2 start cells 'S' (at line 1 column 1, line 4 column 3)"),
    ("S.#\n#..\n---\n#..\n...\n", "no goal cell 'G' in the map."),
    ("S.#\nG..\n---\n#.G\n...\n", "2 goal cells 'G' (at line 2 column 1, line 4 column 3)"),
    ("S.#\n###\n---\n###\n..G\n", "line 5, column 3: the goal is unreachable from the start at line 1, column 1."),
])
def test_bad_voxel_maps_are_refused_in_one_line_naming_the_line(tmp_path, text, expected):
    assert expected in load_error(tmp_path, text)


def test_voxel_maps_are_bounded_like_flat_maps(tmp_path):
    side = 47  # 47 * 47 * 46 > MAX_MAP_CELLS
    floor = "\n".join(["." * side] * side) + "\n"
    text = "S" + floor[1:] + ("---\n" + floor) * 44 + "---\n" + floor[:-2] + "G\n"
    message = load_error(tmp_path, text)
    assert f"at most {MAX_MAP_CELLS} are allowed" in message


def test_a_flat_map_is_unchanged_by_the_voxel_format():
    grid = load_map("m1")
    assert grid.shape == (9, 9) and grid.floors == 1 and len(grid.moves) == 4


# --- random voxel maps -----------------------------------------------------------------------------------------


def test_random_voxel_maps_are_solvable_and_repeatable():
    for seed in range(5):
        grid = load_map(f"random:3x6x5:0.35:{seed}")
        assert grid.shape == (3, 6, 5)
        assert (grid.start, grid.goal) == ((0, 0, 0), (2, 5, 4))
        assert shortest_path(grid) is not None
        assert np.array_equal(grid.obstacles, random_voxels(3, 6, 5, 0.35, seed).obstacles)
    assert not np.array_equal(load_map("random:3x6x5:0.35:0").obstacles, load_map("random:3x6x5:0.35:1").obstacles)


@pytest.mark.parametrize(("spec", "expected"), [
    ("random:3x6x5:0.35", "random:FLOORSxHEIGHTxWIDTH:DENSITY:SEED"),
    ("random:1x6x5:0.35:0", "at least 2x2x2 cells"),
    ("random:3x6x5:1.5:0", "density must be in [0, 1)"),
    ("random:100x100x100:0.1:0", f"at most {MAX_MAP_CELLS} are allowed"),
])
def test_bad_random_voxel_specs_name_the_spec(spec, expected):
    with pytest.raises(MapError, match=re.escape(expected)) as caught:
        load_map(spec)
    assert str(caught.value).startswith(f"{spec}: ")


# --- the built-in maps: the figures of their comments -----------------------------------------------------------


@pytest.mark.parametrize("name", ["m1-3d", "m2-3d"])
def test_builtin_voxel_map_comments_match_the_planners(name):
    grid, figures = load_map(name), stated(name)
    path = fewest_turn_shortest_path(name)
    assert len(shortest_path(name)) - 1 == len(path) - 1 == figures["steps"]
    assert count_turns(path) == figures["turns"] == min(count_turns(p) for p in all_shortest_paths(grid))
    schedule = patrol_schedule(file_patrols(grid, builtin_map_path(name).read_text(encoding="utf-8")))
    assert schedule.shape[1:] == (2, 3)
    moving = space_time_path(name, schedule)
    assert (len(moving) - 1, count_turns(moving)) == (figures["moving_steps"], figures["moving_turns"])
    for t, (cell, nxt) in enumerate(itertools.pairwise(moving)):  # the path really dodges the movers
        occupied = {tuple(c) for c in schedule[t % len(schedule)]} | {tuple(c) for c in
                                                                    schedule[(t + 1) % len(schedule)]}
        assert nxt not in occupied and sum(abs(a - b) for a, b in zip(cell, nxt, strict=True)) == 1


def test_m1_3d_is_obstacle_rich_and_every_path_climbs_through_a_shaft():
    grid = load_map("m1-3d")
    assert grid.shape == (3, 7, 7) and int(grid.obstacles.sum()) >= 60
    assert [tuple(c) for c in np.argwhere(~grid.obstacles[1])] == [(0, 6), (3, 2), (6, 1)]
    assert grid.start[0] == 0 and grid.goal[0] == 2


def test_m2_3d_corridors_are_one_cell_wide_in_every_plane():
    free = ~load_map("m2-3d").obstacles
    for axes in ((1, 2), (0, 1), (0, 2)):  # the floor's plane and the two vertical ones
        f = np.moveaxis(free, axes, (-2, -1))
        blocks = f[..., :-1, :-1] & f[..., 1:, :-1] & f[..., :-1, 1:] & f[..., 1:, 1:]
        assert not blocks.any(), f"a 2x2 free square in the plane of axes {axes}"


def test_path_actions_on_a_voxel_path_rise_and_descend():
    assert path_actions([(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)]) == [4, 3, 5]
    assert count_turns([(0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 0, 1), (2, 1, 1)]) == 2
