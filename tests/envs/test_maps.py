"""The map format, its validation, the built-in maps M1 and M2, and `random_map`."""

from __future__ import annotations

import pickle
import re
from pathlib import Path

import numpy as np
import pytest

from envs import GridMap, MapError, builtin_map_path, load_map, parse_map, random_map
from envs.planning import count_turns, fewest_turn_shortest_path, shortest_path

SMALL_MAP = "S.#\n...\n#.G\n"


def write(tmp_path: Path, text: str, name: str = "map.txt") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def load_error(tmp_path: Path, text: str) -> tuple[Path, str]:
    """Load ``text`` from a file; return the file and the `MapError` message it raised."""
    path = write(tmp_path, text)
    with pytest.raises(MapError) as caught:
        load_map(path)
    return path, str(caught.value)


# --- the built-in maps ----------------------------------------------------------------------------


def test_m1_is_9x9_with_start_top_left_and_goal_bottom_right():
    grid = load_map("m1")
    assert grid.shape == (9, 9)
    assert grid.start == (0, 0)
    assert grid.goal == (8, 8)


def test_m1_is_obstacle_rich():
    assert int(load_map("m1").obstacles.sum()) >= 20


def test_m1_shortest_path_is_16_steps_and_fewest_turns_is_2():
    assert len(shortest_path("m1")) - 1 == 16
    path = fewest_turn_shortest_path("m1")
    assert len(path) - 1 == 16
    assert count_turns(path) == 2


def test_m2_is_11x11_with_start_top_left_and_goal_bottom_right():
    grid = load_map("m2")
    assert grid.shape == (11, 11)
    assert grid.start == (0, 0)
    assert grid.goal == (10, 10)


def test_m2_shortest_path_is_20_steps_and_fewest_turns_is_6():
    assert len(shortest_path("m2")) - 1 == 20
    path = fewest_turn_shortest_path("m2")
    assert len(path) - 1 == 20
    assert count_turns(path) == 6


def test_m2_corridors_are_one_cell_wide():
    free = ~load_map("m2").obstacles
    blocks = free[:-1, :-1] & free[1:, :-1] & free[:-1, 1:] & free[1:, 1:]
    assert not blocks.any(), f"2x2 free blocks with top-left cells {np.argwhere(blocks).tolist()}"


def test_builtin_map_path_points_at_the_shipped_file():
    path = builtin_map_path("m2")
    assert path.name == "m2.txt"
    assert path.is_file()
    assert load_map("m2").source == str(path)


# --- loading --------------------------------------------------------------------------------------


def test_map_error_is_a_value_error():
    assert issubclass(MapError, ValueError)


def test_load_from_path_and_from_str_path_give_the_same_map(tmp_path):
    path = write(tmp_path, SMALL_MAP)
    for spec in (path, str(path)):
        grid = load_map(spec)
        assert grid.source == str(path)
        assert grid.start == (0, 0)
        assert grid.goal == (2, 2)
        np.testing.assert_array_equal(grid.obstacles, [[0, 0, 1], [0, 0, 0], [1, 0, 0]])


def test_load_from_text():
    grid = load_map(SMALL_MAP)
    assert grid.source == "<text>"
    assert (grid.start, grid.goal) == ((0, 0), (2, 2))
    assert grid.obstacles.tolist() == [[False, False, True], [False, False, False], [True, False, False]]


def test_load_from_single_line_text():
    grid = load_map("S..G")
    assert grid.shape == (1, 4)
    assert (grid.start, grid.goal) == ((0, 0), (0, 3))
    assert not grid.obstacles.any()


def test_single_line_text_with_an_obstacle_between_s_and_g_is_unreachable():
    with pytest.raises(MapError, match="unreachable"):
        load_map("S#G")


def test_load_from_builtin_name_reads_the_shipped_file():
    grid = load_map("m1")
    assert grid.source == str(builtin_map_path("m1"))
    assert grid.to_text() == load_map(builtin_map_path("m1")).to_text()


def test_load_from_gridmap_returns_it_unchanged():
    grid = parse_map(SMALL_MAP)
    assert load_map(grid) is grid


def test_missing_file_raises_map_error_naming_it(tmp_path):
    path = tmp_path / "nowhere.txt"
    with pytest.raises(MapError, match=re.escape(f"{path}: map file not found")):
        load_map(path)


def test_unknown_builtin_name_is_a_missing_file():
    with pytest.raises(MapError, match="m9: map file not found"):
        load_map("m9")


def test_directory_raises_map_error(tmp_path):
    with pytest.raises(MapError, match="cannot read the map file"):
        load_map(tmp_path)


def test_comment_and_blank_lines_are_ignored(tmp_path):
    text = "; a comment\nS.#\n  ; indented comment, with # and G in it\n\n...\n#.G\n; trailing\n"
    grid = load_map(write(tmp_path, text))
    assert grid.to_text() == SMALL_MAP


def test_to_text_round_trips():
    grid = load_map("m2")
    again = parse_map(grid.to_text())
    np.testing.assert_array_equal(again.obstacles, grid.obstacles)
    assert (again.start, again.goal) == (grid.start, grid.goal)


def test_gridmap_pickle_round_trip_keeps_cells_and_source():
    grid = load_map("m1")
    again = pickle.loads(pickle.dumps(grid))
    np.testing.assert_array_equal(again.obstacles, grid.obstacles)
    assert (again.start, again.goal, again.source) == (grid.start, grid.goal, grid.source)


def test_trailing_whitespace_and_crlf_are_accepted():
    grid = parse_map("S.#  \r\n...\r\n#.G\r\n")
    assert grid.to_text() == SMALL_MAP


# --- validation: each error names the file and, where there is one, the line and column ------------


def test_empty_file_raises_map_error(tmp_path):
    path, message = load_error(tmp_path, "")
    assert message.startswith(f"{path}: ")
    assert "empty" in message


def test_file_of_only_comments_is_empty(tmp_path):
    path, message = load_error(tmp_path, "; just a comment\n\n")
    assert message.startswith(f"{path}: ")
    assert "empty" in message


def test_ragged_rows_raise_map_error_naming_the_line(tmp_path):
    path, message = load_error(tmp_path, "; header\nS..\n..\n..G\n")
    assert message == f"{path}: line 3: row has 2 cells but the first row has 3."


def test_unknown_character_raises_map_error_naming_line_and_column(tmp_path):
    path, message = load_error(tmp_path, "; header\nS..\n.x.\n..G\n")
    assert message.startswith(f"{path}: line 3, column 2: unknown character 'x'")


def test_no_start_raises_map_error(tmp_path):
    path, message = load_error(tmp_path, "...\n...\n..G\n")
    assert message == f"{path}: no start cell 'S' in the map."


def test_several_starts_raise_map_error_naming_each(tmp_path):
    path, message = load_error(tmp_path, "S..\n.S.\n..G\n")
    assert message.startswith(f"{path}: 2 start cells 'S'")
    assert "line 1 column 1" in message
    assert "line 2 column 2" in message


def test_no_goal_raises_map_error(tmp_path):
    path, message = load_error(tmp_path, "S..\n...\n...\n")
    assert message == f"{path}: no goal cell 'G' in the map."


def test_several_goals_raise_map_error_naming_each(tmp_path):
    path, message = load_error(tmp_path, "S.G\n...\n..G\n")
    assert message.startswith(f"{path}: 2 goal cells 'G'")
    assert "line 1 column 3" in message
    assert "line 3 column 3" in message


def test_unreachable_goal_raises_map_error_naming_goal_and_start(tmp_path):
    path, message = load_error(tmp_path, "; walled off\nS.#.\n..#.\n###G\n")
    assert message == (
        f"{path}: line 4, column 4: the goal is unreachable from the start at line 2, column 1."
    )


def test_text_errors_name_the_given_source():
    with pytest.raises(MapError, match=r"^maps/x\.txt: no goal cell"):
        parse_map("S..\n", source="maps/x.txt")
    with pytest.raises(MapError, match=r"^<text>: no start cell"):
        load_map("..G\n")


# --- random_map -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("height", "width"), [(9, 9), (15, 15), (21, 21), (31, 31), (41, 41), (9, 41), (41, 9)])
@pytest.mark.parametrize("density", [0.2, 0.35])
def test_random_map_is_always_solvable(height, width, density):
    for seed in range(10):
        grid = random_map(height, width, density, seed=seed)
        assert grid.shape == (height, width)
        path = shortest_path(grid)
        assert path is not None, f"seed {seed}: goal unreachable"
        assert path[0] == (0, 0)
        assert path[-1] == (height - 1, width - 1)


def test_random_map_puts_start_top_left_and_goal_bottom_right_on_free_cells():
    grid = random_map(13, 17, 0.3, seed=4)
    assert grid.start == (0, 0)
    assert grid.goal == (12, 16)
    assert not grid.obstacles[grid.start]
    assert not grid.obstacles[grid.goal]


def test_random_map_is_deterministic_for_a_seed():
    first = random_map(21, 21, 0.25, seed=123)
    second = random_map(21, 21, 0.25, seed=123)
    np.testing.assert_array_equal(first.obstacles, second.obstacles)
    assert first.to_text() == second.to_text()


def test_random_map_differs_between_seeds():
    texts = {random_map(21, 21, 0.25, seed=seed).to_text() for seed in range(5)}
    assert len(texts) == 5


def test_random_map_text_loads_back_to_the_same_map():
    grid = random_map(21, 21, 0.3, seed=7)
    np.testing.assert_array_equal(parse_map(grid.to_text()).obstacles, grid.obstacles)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(grid)).obstacles, grid.obstacles)


@pytest.mark.parametrize("density", [0.1, 0.2, 0.3])
def test_random_map_density_is_roughly_respected(density):
    fractions = []
    for seed in range(10):
        obstacles = random_map(41, 41, density, seed=seed).obstacles
        fractions.append(obstacles.sum() / (obstacles.size - 2))  # S and G are always free
    assert float(np.mean(fractions)) == pytest.approx(density, abs=0.02)


def test_random_map_with_zero_density_has_no_obstacles():
    assert not random_map(9, 9, 0.0, seed=0).obstacles.any()


@pytest.mark.parametrize(
    ("height", "width", "density"),
    [(1, 9, 0.2), (9, 1, 0.2), (0, 0, 0.2), (9, 9, -0.1), (9, 9, 1.0), (9, 9, 1.5), (9, 9, float("nan"))],
)
def test_random_map_rejects_bad_arguments(height, width, density):
    with pytest.raises(ValueError):
        random_map(height, width, density, seed=0)


def test_random_map_gives_up_with_value_error_after_max_tries():
    with pytest.raises(ValueError, match="no solvable 41x41 map"):
        random_map(41, 41, 0.9, seed=0, max_tries=3)


def test_random_map_returns_a_gridmap_naming_its_arguments():
    grid = random_map(9, 11, 0.2, seed=5)
    assert isinstance(grid, GridMap)
    assert grid.source == "random_map(9, 11, 0.2, seed=5)"
