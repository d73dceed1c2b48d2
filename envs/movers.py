"""Moving obstacles ("movers") of the dynamic GridNav environments, and their two rules.

A mover occupies one free cell and moves once per robot step, after the robot, by its rule:

- ``patrol``: back and forth along a straight free segment of cells (a `Patrol`), one cell a step, reversing at
  each end. Segments come from the map file (a comment line ``; patrol: R0,C0 R1,C1`` per mover; those movers
  start at the first end, so every episode is the same) or, for movers the file does not give, are chosen at
  reset from the episode's generator (with a random starting point on the segment).
- ``random``: a uniformly random move to a free 4-neighbour (6-neighbour on a voxel map) that is not a wall, not
  the goal, not the robot's cell and not another mover's cell; a mover with no such neighbour stays.

Patrol segments never hold the start or the goal cell, and no two movers' segments share a cell, so movers never
meet each other. Coordinates are ``(row, col)``, on a voxel map ``(floor, row, col)`` and its patrol lines
``; patrol: F0,R0,C0 F1,R1,C1`` (a straight run along a row, a column, or up through the floors); time ``t``
counts robot steps since reset (0 at reset).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envs.gridmap import BUILTIN_MAPS, BUILTIN_VOXEL_MAPS, MOVES, Cell, GridMap, MapError, builtin_map_path

MOVER_RULES = ("patrol", "random")
#: Most movers an env may have (each one adds a check per step; a map rarely has room for more).
MAX_MOVERS = 64
#: Longest segment chosen at reset, in cells (a longer patrol sweeps most of a street and blocks it).
MAX_PATROL_CELLS = 5
#: Longest common period of the map file's patrols, in steps (`schedule_period`, the lcm of their periods): their
#: schedule (`patrol_schedule`) holds every step of it, and planners enumerate each cell at each step. Patrols
#: whose periods share few factors make it grow as a product (fifteen patrols of p + 1 cells, p the primes up to
#: 47, repeat after about 1.2e18 steps), so it is computed, and refused above this bound, before the schedule is
#: built. The shipped dynamic maps repeat every 8 (M1) and 12 (M2) steps.
MAX_SCHEDULE_PERIOD = 10_000
#: A map file's patrol line: ``; patrol: R0,C0 R1,C1`` (0-based row and column of the two ends).
PATROL_LINE = re.compile(r"^\s*;\s*patrol:\s*(\d+)\s*,\s*(\d+)\s+(\d+)\s*,\s*(\d+)\s*$")
#: A voxel map's patrol line: ``; patrol: F0,R0,C0 F1,R1,C1``.
PATROL_LINE_3D = re.compile(r"^\s*;\s*patrol:\s*(\d+)\s*,\s*(\d+)\s*,\s*(\d+)\s+(\d+)\s*,\s*(\d+)\s*,\s*(\d+)\s*$")
_PATROL_WORD = re.compile(r"^\s*;\s*patrol:", re.IGNORECASE)


@dataclass(frozen=True)
class Patrol:
    """A mover going back and forth along ``cells`` (a straight run of free cells, one end to the other).

    ``offset`` is where in its cycle it is at t = 0: cycle index k in [0, `period`), cell ``cells[k]`` for
    k < len(cells), else ``cells[period - k]`` (on the way back).
    """

    cells: tuple[Cell, ...]
    offset: int = 0

    @property
    def period(self) -> int:
        """Steps of one full back-and-forth cycle: 2 (len - 1)."""
        return 2 * (len(self.cells) - 1)

    def at(self, t: int) -> Cell:
        """The mover's cell at time ``t``."""
        k = (t + self.offset) % self.period
        return self.cells[k] if k < len(self.cells) else self.cells[self.period - k]


def segment(grid: GridMap, a: Cell, b: Cell, where: str = "") -> tuple[Cell, ...]:
    """The cells from ``a`` to ``b`` inclusive: a straight free run of at least 2 cells without S or G."""
    prefix = f"{grid.source}: {where}" if where else f"{grid.source}: "
    if sum(i != j for i, j in zip(a, b, strict=True)) != 1:
        line = "one row or one column" if len(a) == 2 else "one row, one column or one vertical"
        raise MapError(f"{prefix}a patrol runs along {line} between two different cells, got {a} to {b}.")
    n = max(abs(j - i) for i, j in zip(a, b, strict=True))
    step = tuple((j - i) // n for i, j in zip(a, b, strict=True))
    cells = tuple(tuple(i + k * d for i, d in zip(a, step, strict=True)) for k in range(n + 1))
    for cell in cells:
        if not grid.is_free(cell) or cell in (grid.start, grid.goal):
            raise MapError(f"{prefix}the patrol {a} to {b} crosses {cell}, which is a wall, outside the map, the "
                           "start or the goal.")
    return cells


def map_text(spec: object) -> str | None:
    """The text of a map spec for its patrol lines: the file of a built-in name or path, or map text itself;
    None for a `GridMap` or a random map (they carry no comments)."""
    if isinstance(spec, GridMap) or spec is None or (isinstance(spec, str) and spec.startswith("random:")):
        return None
    if isinstance(spec, str) and (spec in BUILTIN_MAPS or spec in BUILTIN_VOXEL_MAPS):
        spec = builtin_map_path(spec)
    if isinstance(spec, str) and "\n" in spec:
        return spec
    path = Path(str(spec))
    return path.read_text(encoding="utf-8-sig") if path.is_file() else None


def file_patrols(grid: GridMap, text: str | None) -> list[Patrol]:
    """The patrols of the map's ``; patrol:`` lines, in file order (`MapError` naming the line if one is bad)."""
    patrols: list[Patrol] = []
    for number, line in enumerate((text or "").splitlines(), start=1):
        if not _PATROL_WORD.match(line):
            continue
        voxels = grid.obstacles.ndim == 3
        match = (PATROL_LINE_3D if voxels else PATROL_LINE).match(line)
        if match is None:
            form = "F0,R0,C0 F1,R1,C1" if voxels else "R0,C0 R1,C1"
            raise MapError(f"{grid.source}: line {number}: a patrol line reads '; patrol: {form}'.")
        numbers = [int(match[i]) for i in range(1, len(match.groups()) + 1)]
        half = len(numbers) // 2
        a, b = tuple(numbers[:half]), tuple(numbers[half:])
        patrols.append(Patrol(segment(grid, a, b, f"line {number}: ")))
    _check_disjoint(grid, patrols)
    return patrols


def _check_disjoint(grid: GridMap, patrols: Sequence[Patrol]) -> None:
    seen: set[Cell] = set()
    for patrol in patrols:
        if seen & set(patrol.cells):
            raise MapError(f"{grid.source}: two patrols share a cell ({sorted(seen & set(patrol.cells))[0]}).")
        seen |= set(patrol.cells)


def choose_patrols(grid: GridMap, count: int, taken: set[Cell], rng: np.random.Generator,
                   tries: int = 200) -> list[Patrol]:
    """``count`` new patrols on straight free runs of 2 to `MAX_PATROL_CELLS` cells, without S, G or a cell
    in ``taken``, each with a random starting point; `MapError` when the map has no room for them."""
    blocked = set(taken) | {grid.start, grid.goal}
    free = [c for c in grid.free_cells() if c not in blocked]
    patrols: list[Patrol] = []
    for _ in range(tries * max(count, 1)):
        if len(patrols) == count:
            return patrols
        if not free:
            break
        start = free[int(rng.integers(len(free)))]
        move = grid.moves[int(rng.integers(len(grid.moves)))]
        length = int(rng.integers(2, MAX_PATROL_CELLS + 1))
        cells = [start]
        while len(cells) < length:
            nxt = tuple(c + d for c, d in zip(cells[-1], move, strict=True))
            if not grid.is_free(nxt) or nxt in blocked:
                break
            cells.append(nxt)
        if len(cells) < 2:
            continue
        patrol = Patrol(tuple(cells), int(rng.integers(2 * (len(cells) - 1))))
        patrols.append(patrol)
        blocked |= set(cells)
        free = [c for c in free if c not in blocked]
    if len(patrols) == count:
        return patrols
    raise MapError(f"{grid.source}: no room for {count} more patrol segment(s) of 2 or more free cells that avoid "
                   "the start, the goal and each other.")


def place_random(grid: GridMap, count: int, rng: np.random.Generator) -> list[Cell]:
    """``count`` distinct free cells, not S or G, drawn without replacement (the random movers at reset)."""
    free = [c for c in grid.free_cells() if c not in (grid.start, grid.goal)]
    if len(free) < count:
        raise MapError(f"{grid.source}: {count} movers need {count} free cells besides the start and the goal; "
                       f"the map has {len(free)}.")
    picks = rng.choice(len(free), size=count, replace=False)
    return [free[int(i)] for i in picks]


def random_step(grid: GridMap, movers: Sequence[Cell], robot: Cell, rng: np.random.Generator) -> list[Cell]:
    """The random movers' next cells, one after the other: each to a uniformly drawn free neighbour that is not
    the goal, the robot's cell, or a cell another mover holds (its new cell if it already moved); else it stays."""
    cells = list(movers)
    for i, cell in enumerate(cells):
        if len(cell) == 2:
            row, col = cell
            around = [(row + dr, col + dc) for dr, dc in MOVES]
        else:
            around = [tuple(c + d for c, d in zip(cell, move, strict=True)) for move in grid.moves]
        options = [n for n in around if grid.is_free(n) and n != grid.goal and n != robot and n not in cells]
        if options:
            cells[i] = options[int(rng.integers(len(options)))]
    return cells


def schedule_period(patrols: Sequence[Patrol]) -> int:
    """The period after which every patrol is back where it started: the lcm of their periods (1 if none)."""
    return math.lcm(*(p.period for p in patrols)) if patrols else 1


def patrol_schedule(patrols: Sequence[Patrol]) -> np.ndarray:
    """The patrols' cells over one common period: int array (period, movers, 2), [t, i] = (row, col); on a voxel
    map (period, movers, 3), [t, i] = (floor, row, col)."""
    period = schedule_period(patrols)
    schedule = np.empty((period, len(patrols), len(patrols[0].cells[0]) if patrols else 2), dtype=np.int64)
    steps = np.arange(period)
    for i, patrol in enumerate(patrols):  # one patrol's cycle of cells, repeated over the common period
        cycle = np.array([patrol.at(t) for t in range(patrol.period)], dtype=np.int64)
        schedule[:, i] = cycle[steps % patrol.period]
    return schedule


def check_schedule_period(grid: GridMap, patrols: Sequence[Patrol]) -> None:
    """`MapError` when the patrols' common period (`schedule_period`, computed without building anything) is
    longer than `MAX_SCHEDULE_PERIOD` steps."""
    period = schedule_period(patrols)
    if period <= MAX_SCHEDULE_PERIOD:
        return
    shown = f"{period}" if period < 10**12 else f"about {period:.1e}"
    periods = sorted({p.period for p in patrols})
    listed = ", ".join(map(str, periods[:8])) + (", ..." if len(periods) > 8 else "")
    raise MapError(f"{grid.source}: the {len(patrols)} patrols repeat together only after {shown} steps (the least "
                   f"common multiple of their periods {listed}); at most {MAX_SCHEDULE_PERIOD} are allowed, since "
                   "the schedule holds every step: give the patrols lengths whose periods share factors (a "
                   "patrol of n cells has period 2(n-1)).")


class Movers:
    """The movers of one environment: their rule, the patrols the map file fixes, and where they are now.

    Args:
        grid: the map.
        count: number of movers (0 to `MAX_MOVERS`).
        rule: one of `MOVER_RULES`.
        fixed: patrols given by the map file (used first, in order, by the ``patrol`` rule).
    """

    def __init__(self, grid: GridMap, count: int, rule: str, fixed: Sequence[Patrol] = ()) -> None:
        self.grid = grid
        self.count = count
        self.rule = rule
        self.fixed = list(fixed)[:count] if rule == "patrol" else []
        check_schedule_period(grid, self.fixed)
        self.patrols: list[Patrol] = list(self.fixed)
        self.cells: list[Cell] = [p.at(0) for p in self.patrols]
        #: The movers' cells over one period (`patrol_schedule`) when they are the same in every episode (every
        #: mover a patrol of the map file); None otherwise (random movers, or patrols chosen at reset).
        self.schedule: np.ndarray | None = patrol_schedule(self.fixed) \
            if rule == "patrol" and len(self.fixed) == count else None

    def reset(self, rng: np.random.Generator) -> list[Cell]:
        """Place the movers for a new episode (t = 0) from ``rng``; their cells."""
        if self.rule == "patrol":
            chosen = choose_patrols(self.grid, self.count - len(self.fixed),
                                    {c for p in self.fixed for c in p.cells}, rng) if self.count > len(self.fixed) \
                else []
            self.patrols = self.fixed + chosen
            self.cells = [p.at(0) for p in self.patrols]
        else:
            self.cells = place_random(self.grid, self.count, rng)
        return self.cells

    def advance(self, t: int, robot: Cell, rng: np.random.Generator) -> list[Cell]:
        """Move every mover once, to its cell at time ``t`` (patrols) or by `random_step` around ``robot``."""
        if self.rule == "patrol":
            self.cells = [p.at(t) for p in self.patrols]
        else:
            self.cells = random_step(self.grid, self.cells, robot, rng)
        return self.cells
