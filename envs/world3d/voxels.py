"""Voxel maps: the text format of a map of several floors, and procedural voxel maps (`random_voxels`).

A voxel map file is the flat map format (`envs.gridmap`) with its floors one after the other, floor 0 first,
separated by a line of three or more dashes (``---``):

- ``#`` obstacle, ``.`` free, ``S`` start, ``G`` goal; S and G may lie on any floor (exactly one of each);
- lines starting with ``;`` are comments (``; patrol: F0,R0,C0 F1,R1,C1`` lines give movers, `envs.movers`),
  blank lines are ignored;
- every floor has the same number of rows and every row the same width; G reachable from S by the six moves
  (`envs.gridmap.MOVES_3D`: along a row or a column, or one floor up or down).

Cells are ``(floor, row, col)``, ``(0, 0, 0)`` the top-left cell of floor 0. The loader is the flat maps' one
(`envs.gridmap.load_map`, `envs.gridmap.parse_map`), with the same one-line `MapError` messages.
"""

from __future__ import annotations

import re

import numpy as np

from envs.gridmap import (
    _CHARS,
    _MAP_LIKE,
    COMMENT_CHAR,
    FLOOR_SEPARATOR,
    GOAL_CHAR,
    MAX_MAP_CELLS,
    OBSTACLE_CHAR,
    START_CHAR,
    GridMap,
    MapError,
    random_grid,
    reachable,
)

#: ``random:FxHxW:DENSITY:SEED``: a procedural voxel map by `random_voxels`, e.g. ``random:3x7x7:0.25:1``.
RANDOM_SPEC_3D = re.compile(r"^random:(\d+)x(\d+)x(\d+):([0-9]*\.?[0-9]+):(\d+)$")
#: ``random:FxHxW:DENSITY`` (no seed): a fresh `random_voxels` map at each reset (``GridNav3DEnv``).
RANDOM_DRAW_3D = re.compile(r"^random:(\d+)x(\d+)x(\d+):([0-9]*\.?[0-9]+)$")

Row = tuple[int, str]  # (1-based line number, row text)


def _floors(text: str, source: str) -> list[tuple[int, list[Row]]]:
    """The floors of ``text``: (line number of the floor's first line, its rows), comments and blanks dropped."""
    floors: list[tuple[int, list[Row]]] = [(1, [])]
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip()
        if FLOOR_SEPARATOR.match(line.strip()):
            if not floors[-1][1]:
                raise MapError(f"{source}: line {number}: floor {len(floors) - 1} has no rows before this '---'.")
            floors.append((number, []))
        elif line and not line.lstrip().startswith(COMMENT_CHAR):
            floors[-1][1].append((number, line))
    if not floors[-1][1]:
        raise MapError(f"{source}: line {floors[-1][0]}: floor {len(floors) - 1} after this '---' has no rows.")
    return floors


def _check_shape(floors: list[tuple[int, list[Row]]], source: str) -> tuple[int, int]:
    """(height, width) shared by every floor; `MapError` naming the first line that breaks it."""
    first = floors[0][1]
    height, width = len(first), len(first[0][1])
    if len(floors) * height * width > MAX_MAP_CELLS:
        raise MapError(f"{source}: the map has {len(floors)}x{height}x{width} = {len(floors) * height * width} "
                       f"cells; at most {MAX_MAP_CELLS} are allowed.")
    if sum(char in _CHARS for char in first[0][1]) < _MAP_LIKE * width:
        raise MapError(f"{source}: line {first[0][0]}: this is not a map (a map's rows are made of '#', '.', 'S' "
                       "and 'G').")
    for index, (separator, rows) in enumerate(floors):
        if len(rows) != height:
            raise MapError(f"{source}: line {separator}: floor {index} has {len(rows)} rows but floor 0 has "
                           f"{height}; every floor has the same size.")
        for number, line in rows:
            if len(line) != width:
                raise MapError(f"{source}: line {number}: row has {len(line)} cells but the first row has {width}.")
    return height, width


def parse_voxels(text: str, source: str = "<text>") -> GridMap:
    """Parse and validate voxel map text (floors separated by ``---`` lines); raise `MapError` naming
    ``source`` and the line/column."""
    floors = _floors(text, source)
    height, width = _check_shape(floors, source)
    obstacles = np.zeros((len(floors), height, width), dtype=bool)
    found: dict[str, list[tuple[int, int, tuple[int, int, int]]]] = {START_CHAR: [], GOAL_CHAR: []}
    for f, (_, rows) in enumerate(floors):
        for r, (number, line) in enumerate(rows):
            for c, char in enumerate(line):
                if char not in _CHARS:
                    raise MapError(f"{source}: line {number}, column {c + 1}: unknown character {char!r} "
                                   "(expected '#', '.', 'S' or 'G').")
                obstacles[f, r, c] = char == OBSTACLE_CHAR
                if char in found:
                    found[char].append((number, c + 1, (f, r, c)))
    for label, char in (("start", START_CHAR), ("goal", GOAL_CHAR)):
        if not found[char]:
            raise MapError(f"{source}: no {label} cell '{char}' in the map.")
        if len(found[char]) > 1:
            where = ", ".join(f"line {n} column {c}" for n, c, _ in found[char])
            raise MapError(f"{source}: {len(found[char])} {label} cells '{char}' (at {where}); exactly one is "
                           "allowed.")
    (s_line, s_col, start), (g_line, g_col, goal) = found[START_CHAR][0], found[GOAL_CHAR][0]
    if not reachable(obstacles, start, goal):
        raise MapError(f"{source}: line {g_line}, column {g_col}: the goal is unreachable from the start at line "
                       f"{s_line}, column {s_col}.")
    return GridMap(obstacles=obstacles, start=start, goal=goal, source=source)


def random_voxels(floors: int, height: int, width: int, density: float = 0.25, seed: int | None = None,
                  max_tries: int = 1000) -> GridMap:
    """A random solvable voxel map with S at (0, 0, 0) and G at the far corner (floors-1, height-1, width-1).

    At most `MAX_MAP_CELLS` cells. Each cell other than S and G is an obstacle with probability ``density``
    (0 <= density < 1); draws from one ``numpy`` generator seeded by ``seed`` are repeated until G is reachable
    from S, so the map is solvable by construction and the same arguments always give the same map.
    """
    return random_grid("random_voxels", (floors, height, width), density, seed, max_tries)


def random_voxels_from_spec(spec: str) -> GridMap:
    """The map of a `RANDOM_SPEC_3D` string; `MapError` naming the spec when it is malformed or unsolvable."""
    match = RANDOM_SPEC_3D.match(spec)
    if match is None:
        raise MapError(f"{spec}: a random voxel map is written random:FLOORSxHEIGHTxWIDTH:DENSITY:SEED, e.g. "
                       "random:3x7x7:0.25:1.")
    try:
        return random_voxels(int(match[1]), int(match[2]), int(match[3]), float(match[4]), int(match[5]))
    except ValueError as exc:
        raise MapError(f"{spec}: {exc}.") from None
