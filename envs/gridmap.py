"""Grid maps: the text format, its validation, the loaded `GridMap`, and procedural maps (`random_map`).

Map text format, one row per line, top row first:

- ``#`` obstacle, ``.`` free, ``S`` start (free), ``G`` goal (free);
- lines starting with ``;`` are comments, blank lines are ignored;
- every row has the same width; exactly one ``S`` and one ``G``; G reachable from S.

Coordinates are ``(row, col)`` with ``(0, 0)`` the top-left cell.

Voxel maps (`envs.world3d`) stack such layers, floors 0, 1, ... in one file, separated by a line of dashes
(`FLOOR_SEPARATOR`); their cells are ``(floor, row, col)`` and `GridMap` holds them alike (``obstacles`` of shape
(floors, height, width)). `parse_map` and `load_map` read both.
"""

from __future__ import annotations

import os
import re
import stat
from collections import deque
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

Cell = tuple[int, int]
#: A cell of a voxel map: (floor, row, col).
Voxel = tuple[int, int, int]

OBSTACLE_CHAR = "#"
FREE_CHAR = "."
START_CHAR = "S"
GOAL_CHAR = "G"
COMMENT_CHAR = ";"
_CHARS = {OBSTACLE_CHAR, FREE_CHAR, START_CHAR, GOAL_CHAR}

#: Moves in action order: 0 up, 1 down, 2 left, 3 right, as (d_row, d_col).
MOVES: tuple[Cell, ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))
#: Moves of a voxel map in action order: 0 up, 1 down, 2 left, 3 right on the floor, 4 a floor up (floor + 1),
#: 5 a floor down, as (d_floor, d_row, d_col).
MOVES_3D: tuple[Voxel, ...] = ((0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1), (1, 0, 0), (-1, 0, 0))
#: A line of three or more dashes separates the floors of a voxel map.
FLOOR_SEPARATOR = re.compile(r"^-{3,}$")

#: Names of the maps shipped in ``envs/maps/`` (`builtin_map_path`): the paper's M1 and M2, and the same maps with
#: the patrol lines of their moving obstacles (``envs.movers``).
BUILTIN_MAPS = ("m1", "m2", "m1-dynamic", "m2-dynamic")
#: Names of the voxel maps shipped in ``envs/maps/`` (`envs.world3d`): the M1-like block layout over floors and
#: the M2-like narrow 3-D corridor, each with the patrol lines of its movers.
BUILTIN_VOXEL_MAPS = ("m1-3d", "m2-3d")

#: Most cells a map may have (about 316x316); the paper's maps have 81 and 121. A run holds several arrays of
#: one value per cell and state, so an unbounded map ends in an out-of-memory kill instead of an error.
MAX_MAP_CELLS = 100_000
#: Largest map file read, in bytes: room for `MAX_MAP_CELLS` cells, line ends and comments.
MAX_MAP_BYTES = 1 << 20
#: Share of a map's first row that must be map characters for an unknown one to be quoted in the error; below
#: it, the file is not a map at all (a system file given by mistake) and none of its content is echoed.
_MAP_LIKE = 0.5


def moves_for(ndim: int) -> tuple[tuple[int, ...], ...]:
    """The moves of a map with ``ndim`` axes: `MOVES` (2) or `MOVES_3D` (3)."""
    return MOVES if ndim == 2 else MOVES_3D


class MapError(ValueError):
    """A map that cannot be used; the message names the file and the line/column."""


@dataclass(frozen=True, eq=False)
class GridMap:
    """A static grid world, flat or (a voxel map) of several floors.

    Attributes:
        obstacles: bool array of shape (height, width), or (floors, height, width) for a voxel map, True where a
            cell is an obstacle.
        start: the start cell (row, col), or (floor, row, col).
        goal: the goal cell, as ``start``.
        source: where the map came from (a file path or ``"<text>"``), used in messages.
    """

    obstacles: np.ndarray
    start: Cell
    goal: Cell
    source: str = "<text>"

    @property
    def height(self) -> int:
        return int(self.obstacles.shape[-2])

    @property
    def width(self) -> int:
        return int(self.obstacles.shape[-1])

    @property
    def floors(self) -> int:
        """Number of floors: 1 for a flat map."""
        return int(self.obstacles.shape[0]) if self.obstacles.ndim == 3 else 1

    @property
    def shape(self) -> tuple[int, ...]:
        """(height, width), or (floors, height, width) for a voxel map."""
        return tuple(int(n) for n in self.obstacles.shape)

    @property
    def moves(self) -> tuple[tuple[int, ...], ...]:
        """The moves in action order (`MOVES` or `MOVES_3D`)."""
        return moves_for(self.obstacles.ndim)

    def in_bounds(self, cell: Cell) -> bool:
        if len(cell) == 2:
            return 0 <= cell[0] < self.obstacles.shape[0] and 0 <= cell[1] < self.obstacles.shape[1]
        return all(0 <= c < n for c, n in zip(cell, self.obstacles.shape, strict=True))

    def is_free(self, cell: Cell) -> bool:
        """True when ``cell`` is inside the grid and not an obstacle."""
        return self.in_bounds(cell) and not self.obstacles[cell]

    def free_cells(self) -> list[Cell]:
        """All free cells in row-major order (floor by floor for a voxel map)."""
        return [tuple(int(i) for i in cell) for cell in np.argwhere(~self.obstacles)]

    def neighbours(self, cell: Cell) -> list[tuple[int, Cell]]:
        """``(action, next_cell)`` for every move from ``cell`` into a free cell."""
        out = []
        if len(cell) == 2:
            for action, (dr, dc) in enumerate(MOVES):
                nxt = (cell[0] + dr, cell[1] + dc)
                if self.is_free(nxt):
                    out.append((action, nxt))
            return out
        for action, move in enumerate(self.moves):
            nxt = tuple(c + d for c, d in zip(cell, move, strict=True))
            if self.is_free(nxt):
                out.append((action, nxt))
        return out

    def to_text(self) -> str:
        """The map in the text format (no comments), newline-terminated; floors of a voxel map separated by
        ``---`` lines."""
        if self.obstacles.ndim == 3:
            return "---\n".join(self._floor(f).to_text() for f in range(self.floors))
        rows = []
        for r in range(self.height):
            row = []
            for c in range(self.width):
                if (r, c) == self.start:
                    row.append(START_CHAR)
                elif (r, c) == self.goal:
                    row.append(GOAL_CHAR)
                else:
                    row.append(OBSTACLE_CHAR if self.obstacles[r, c] else FREE_CHAR)
            rows.append("".join(row))
        return "\n".join(rows) + "\n"


    def _floor(self, floor: int) -> GridMap:
        """Floor ``floor`` of a voxel map as a flat map; S and G only where they lie on it (for `to_text`)."""
        start = self.start[1:] if self.start[0] == floor else (-1, -1)
        goal = self.goal[1:] if self.goal[0] == floor else (-1, -1)
        return GridMap(self.obstacles[floor], start, goal, self.source)


def reachable(obstacles: np.ndarray, start: Cell, goal: Cell) -> bool:
    """True when ``goal`` can be reached from ``start`` by 4-connected moves over free cells (6-connected on a
    voxel map)."""
    if obstacles.ndim == 3:
        return _reachable_nd(obstacles, start, goal)
    height, width = obstacles.shape
    seen = np.zeros_like(obstacles, dtype=bool)
    seen[start] = True
    queue = deque([start])
    while queue:
        r, c = queue.popleft()
        if (r, c) == goal:
            return True
        for dr, dc in MOVES:
            nr, nc = r + dr, c + dc
            if 0 <= nr < height and 0 <= nc < width and not obstacles[nr, nc] and not seen[nr, nc]:
                seen[nr, nc] = True
                queue.append((nr, nc))
    return False


def _reachable_nd(obstacles: np.ndarray, start: tuple[int, ...], goal: tuple[int, ...]) -> bool:
    """`reachable` on a voxel map: breadth-first search over the 6-connected free cells."""
    grid = GridMap(obstacles, start, goal)
    seen = {start}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            return True
        for _, nxt in grid.neighbours(cell):
            if nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return False


def parse_map(text: str, source: str = "<text>") -> GridMap:
    """Parse and validate map text, flat or (with `FLOOR_SEPARATOR` lines) a voxel map; raise `MapError` naming
    ``source`` and the line/column."""
    if any(FLOOR_SEPARATOR.match(line.strip()) for line in text.splitlines()):
        from envs.world3d.voxels import parse_voxels  # the voxel format builds on this module

        return parse_voxels(text, source)
    rows: list[tuple[int, str]] = []  # (1-based line number, row text)
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip()
        if not line or line.lstrip().startswith(COMMENT_CHAR):
            continue
        rows.append((number, line))
    if not rows:
        raise MapError(f"{source}: the map is empty (no rows of '#', '.', 'S', 'G').")
    width = len(rows[0][1])
    if len(rows) * width > MAX_MAP_CELLS:
        raise MapError(f"{source}: the map has {len(rows)}x{width} = {len(rows) * width} cells; at most "
                       f"{MAX_MAP_CELLS} are allowed.")
    first = rows[0][1]
    if sum(char in _CHARS for char in first) < _MAP_LIKE * len(first):
        raise MapError(f"{source}: line {rows[0][0]}: this is not a map (a map's rows are made of '#', '.', 'S' "
                       "and 'G').")
    starts: list[tuple[int, int, Cell]] = []
    goals: list[tuple[int, int, Cell]] = []
    obstacles = np.zeros((len(rows), width), dtype=bool)
    for r, (number, line) in enumerate(rows):
        if len(line) != width:
            raise MapError(
                f"{source}: line {number}: row has {len(line)} cells but the first row has {width}."
            )
        for c, char in enumerate(line):
            if char not in _CHARS:
                raise MapError(
                    f"{source}: line {number}, column {c + 1}: unknown character {char!r} "
                    "(expected '#', '.', 'S' or 'G')."
                )
            obstacles[r, c] = char == OBSTACLE_CHAR
            if char == START_CHAR:
                starts.append((number, c + 1, (r, c)))
            elif char == GOAL_CHAR:
                goals.append((number, c + 1, (r, c)))
    for label, char, found in (("start", START_CHAR, starts), ("goal", GOAL_CHAR, goals)):
        if not found:
            raise MapError(f"{source}: no {label} cell '{char}' in the map.")
        if len(found) > 1:
            where = ", ".join(f"line {n} column {c}" for n, c, _ in found)
            raise MapError(f"{source}: {len(found)} {label} cells '{char}' (at {where}); exactly one is allowed.")
    (s_line, s_col, start), (g_line, g_col, goal) = starts[0], goals[0]
    if not reachable(obstacles, start, goal):
        raise MapError(
            f"{source}: line {g_line}, column {g_col}: the goal is unreachable from the start "
            f"at line {s_line}, column {s_col}."
        )
    return GridMap(obstacles=obstacles, start=start, goal=goal, source=source)


def random_map(height: int, width: int, density: float = 0.25, seed: int | None = None,
               max_tries: int = 1000) -> GridMap:
    """A random solvable map with S at the top-left and G at the bottom-right.

    At most `MAX_MAP_CELLS` cells.
    Each cell other than S and G is an obstacle with probability ``density`` (0 <= density < 1).
    Draws are repeated from one ``numpy`` generator seeded by ``seed`` until G is reachable from S,
    so the same arguments always give the same map.
    """
    return random_grid("random_map", (height, width), density, seed, max_tries)


def random_grid(maker: str, shape: tuple[int, ...], density: float, seed: int | None, max_tries: int) -> GridMap:
    """`random_map` on a grid of any ``shape`` (2-D, or 3-D for `envs.world3d.voxels.random_voxels`): S at the
    first corner, G at the last, obstacles drawn until G is reachable; ``maker`` names the caller in errors and
    in the map's ``source``."""
    size = "x".join(map(str, shape))
    if min(shape) < 2:
        raise ValueError(f"{maker} needs at least {'x'.join(['2'] * len(shape))} cells, got {size}")
    cells = int(np.prod(shape))
    if cells > MAX_MAP_CELLS:
        raise ValueError(f"{size} = {cells} cells; at most {MAX_MAP_CELLS} are allowed")
    if not 0.0 <= density < 1.0:
        raise ValueError(f"density must be in [0, 1), got {density}")
    rng = np.random.default_rng(seed)
    start, goal = tuple(0 for _ in shape), tuple(n - 1 for n in shape)
    for _ in range(max_tries):
        obstacles = rng.random(shape) < density
        obstacles[start] = obstacles[goal] = False
        if reachable(obstacles, start, goal):
            return GridMap(obstacles=obstacles, start=start, goal=goal,
                           source=f"{maker}({', '.join(map(str, shape))}, {density}, seed={seed})")
    raise ValueError(f"no solvable {size} map at density {density} in {max_tries} draws")


def builtin_map_path(name: str) -> Path:
    """Path of a map shipped with the package (a name of `BUILTIN_MAPS` or `BUILTIN_VOXEL_MAPS`)."""
    return Path(str(resources.files("envs") / "maps" / f"{name}.txt"))


#: ``random:HxW:DENSITY:SEED``, a procedural map by `random_map`, e.g. ``random:21x21:0.25:3``.
RANDOM_SPEC = re.compile(r"^random:(\d+)x(\d+):([0-9]*\.?[0-9]+):(\d+)$")
#: ``random:HxW:DENSITY`` or ``random:H:W:DENSITY`` (no seed): a map distribution, a fresh `random_map` at each
#: reset of the environment, drawn from the episode's generator (``GridNavEnv``; `load_map` refuses it).
RANDOM_DRAW = re.compile(r"^random:(\d+)[x:](\d+):([0-9]*\.?[0-9]+)$")


def load_map(spec: GridMap | str | Path | None) -> GridMap:
    """Load a map from a `GridMap`, a built-in name (``m1``/``m2``), a `RANDOM_SPEC` string, a file path, or
    map text.

    A string holding a newline, or made only of map characters, is map text; anything else is a path.
    None (``gymnasium.make("GridNav-v0")`` without ``map=``) is a `MapError` naming the option.
    """
    if spec is None:
        raise MapError("no map given: pass the option map= (a built-in name 'm1' or 'm2', a map file path, map "
                       "text, or 'random:HxW:DENSITY:SEED').")
    if isinstance(spec, GridMap):
        return spec
    if isinstance(spec, str) and spec.startswith("random:"):
        if spec.count("x") == 2:
            from envs.world3d.voxels import random_voxels_from_spec  # the voxel format builds on this module

            return random_voxels_from_spec(spec)
        return _random_from_spec(spec)
    if isinstance(spec, str) and (spec in BUILTIN_MAPS or spec in BUILTIN_VOXEL_MAPS):
        spec = builtin_map_path(spec)
    if isinstance(spec, str) and ("\n" in spec or (spec and set(spec) <= _CHARS)):
        return parse_map(spec)
    path = Path(spec)
    return parse_map(_read_map_file(path), str(path))


def _read_map_file(path: Path) -> str:
    """The text of a map file: a regular file of at most `MAX_MAP_BYTES`, UTF-8 with or without a BOM."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # /dev/zero reads forever, a FIFO blocks until written
            raise MapError(f"{path}: cannot read the map file (not a regular file).")
        with open(path, "rb") as handle:
            data = handle.read(MAX_MAP_BYTES + 1)
        if len(data) > MAX_MAP_BYTES:
            raise MapError(f"{path}: the map file is larger than {MAX_MAP_BYTES} bytes, the limit of a map.")
        return data.decode("utf-8-sig")  # a BOM is accepted, as in configs
    except FileNotFoundError:
        raise MapError(f"{path}: map file not found.") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"{path}: cannot read the map file ({exc.__class__.__name__}).") from None


def _random_from_spec(spec: str) -> GridMap:
    match = RANDOM_SPEC.match(spec)
    if match is None:
        raise MapError(f"{spec}: a random map is written random:HEIGHTxWIDTH:DENSITY:SEED, e.g. random:21x21:0.25:3.")
    height, width, density, seed = int(match[1]), int(match[2]), float(match[3]), int(match[4])
    try:
        return random_map(height, width, density, seed)
    except ValueError as exc:
        raise MapError(f"{spec}: {exc}.") from None
