"""The grid-navigation environment of the paper (sections 3.4-3.6)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.gridmap import MOVES, RANDOM_DRAW, Cell, GridMap, MapError, load_map, random_map
from envs.movers import MAX_MOVERS, MOVER_RULES, Movers, file_patrols, map_text
from envs.view import egocentric, egocentric_nd, parse_view

#: Cell codes of the observation grid (the default ``encoding="codes"``).
FREE = 0.0
OBSTACLE = -1.0
GOAL = 0.5
AGENT = 1.0
#: Code of a mover's cell (``encoding="codes"``); 0.25 in ``binary``; its own plane in ``onehot``.
MOVER = -0.5

ACTION_NAMES = ("up", "down", "left", "right")
#: ``info["heading"]`` before the first move of an episode (a move's action is 0-3).
NO_HEADING = -1
COLLISION_MODES = ("terminate", "stay")

#: Observation encodings (``encoding=``), see the class docstring.
#: ``codes``: one plane, free 0, obstacle -1, goal 0.5, agent 1 (ours since the first round).
#: ``binary``: one plane, free 1, obstacle 0, agent 0.5, goal unmarked (1, as free): the Keras "qmaze" tutorials'.
#: ``onehot``: three 0/1 planes, obstacle, goal, agent (and a fourth, movers, when the env has movers).
ENCODINGS = ("codes", "binary", "onehot")
#: (free, obstacle, goal, agent) cell values of the one-plane encodings.
PLANE_VALUES = {"codes": (FREE, OBSTACLE, GOAL, AGENT), "binary": (1.0, 0.0, 1.0, 0.5)}
#: A mover's cell value in the one-plane encodings.
MOVER_VALUES = {"codes": MOVER, "binary": 0.25}
#: Plane index of the obstacle, goal, agent and (with movers) mover planes of ``onehot``.
ONEHOT_OBSTACLE, ONEHOT_GOAL, ONEHOT_AGENT, ONEHOT_MOVER = 0, 1, 2, 3

#: RGB of a mover in ``rgb_array`` images (and in ``harness play``'s GIFs).
MOVER_RGB = (230, 120, 20)

_COLOURS = {  # RGB for rgb_array rendering
    "free": (255, 255, 255),
    "obstacle": (40, 40, 40),
    "goal": (46, 160, 67),
    "agent": (31, 119, 180),
    "mover": MOVER_RGB,
    "grid": (200, 200, 200),
}


class GridNavEnv(gym.Env):
    """A mobile robot on a static occupancy grid, moving one cell at a time towards a target.

    ## Description
    The robot starts at the map's ``S`` cell and must reach its ``G`` cell; obstacles (``#``) and the
    grid border are impassable. This is the environment of the paper's section 3 (M1 and M2 in 4.1).

    ## Action Space
    ``Discrete(4)``: 0 up (row - 1), 1 down (row + 1), 2 left (col - 1), 3 right (col + 1).

    ## Observation Space
    ``Box(-1, 1, (height, width), float32)``: the 2-D grid the paper's network flattens, with cell codes
    0.0 free, -1.0 obstacle, 0.5 goal, 1.0 agent (the agent's code replaces the cell it stands on).
    With ``observe_heading=True``: ``Box(-1, 1, (2, height, width), float32)``, channel 0 that grid and channel 1
    zero but at the agent's cell, which holds its heading, the direction of its last move: 0.0 none yet,
    0.25 up, 0.5 down, 0.75 left, 1.0 right. A turn penalty needs it: without it the state is not Markov.
    The paper does not say how it encodes the grid; ``encoding`` picks one of `ENCODINGS`: ``"codes"`` (the
    above, default), ``"binary"`` (``Box(0, 1)``: free 1.0, obstacle 0.0, agent 0.5, the goal unmarked, as in
    the Keras "qmaze" tutorials) or ``"onehot"`` (``Box(0, 1, (3, height, width))``: 0/1 planes of obstacles,
    the goal and the agent). The heading channel, when observed, is appended as one more plane.
    Movers (``n_movers > 0``) are drawn with their own code: -0.5 in ``codes``, 0.25 in ``binary``, and a fourth
    0/1 plane (after the agent's) in ``onehot``. With ``view={"radius": r}`` the observation is the robot's
    (2r+1)x(2r+1) window of those planes, cells outside the map reading as obstacles, plus two planes holding the
    goal's row and column offset (`envs.view`): ``Box(-1, 1, (planes + 2, 2r + 1, 2r + 1))`` on any map size.

    ## Rewards
    +1 on reaching the goal, -1 on moving into an obstacle or off the grid, 0 otherwise (paper Eq. 4).
    A collision with a mover is a collision too (-1): moving into the cell a mover holds (swapping cells with it
    included), or a mover moving into the robot's cell. Movers move after the robot, once per step
    (`envs.movers`: ``patrol`` along a segment of the map file's ``; patrol:`` lines or one chosen at reset,
    ``random`` to a free neighbour other than the goal and the robot's cell).
    Optional ``step_penalty`` is subtracted on every step that does not reach the goal, and
    ``turn_penalty`` on every move that changes direction. Both default to 0 (the paper's reward).

    ## Termination
    ``terminated`` on reaching the goal (``info["is_success"] = True``) and, with
    ``on_collision="terminate"`` (the default, the paper's reset on collision), on a collision
    (``info["collision"] = True``). With ``on_collision="stay"`` the robot stays where it was and the
    episode goes on. ``truncated`` only comes from the time limit (``max_episode_steps``).

    ``info`` always holds ``position`` (row, col), ``heading`` (the last move's action, `NO_HEADING` = -1 before
    the first; an int from ``reset`` on, so Gymnasium's vector environments can stack it),
    ``steps`` and ``turns`` so far, ``is_success`` and ``collision``; a turn is a move whose direction differs
    from the previous move's. With movers, ``movers`` (their cells, (row, col) each) and, when every episode's
    movers are the same (patrols from the map file), ``phase``: the step count modulo their common period.

    ## Registered Configurations
    - ``GridNav-M1-v0``: map M1 (9x9), ``max_episode_steps=1000``.
    - ``GridNav-M2-v0``: map M2 (11x11), ``max_episode_steps=1000``.
    - ``GridNav-v0``: any map via ``map=`` (a file path or the map text), ``max_episode_steps=1000``.
    - ``GridNav-Dynamic-M1-v0``, ``GridNav-Dynamic-M2-v0``: M1, M2 with 2 patrolling movers (the patrol lines of
      ``envs/maps/m1-dynamic.txt``, ``m2-dynamic.txt``); ``GridNav-Dynamic-v0``: any map, 2 movers.

    Args:
        map: the map: a `GridMap`, a built-in name (``"m1"``, ``"m2"``...), a file path, map text, or
            ``random:HxW:DENSITY`` (also ``random:H:W:DENSITY``): a fresh solvable `random_map` at each reset,
            drawn from the episode's generator (before the first reset, the map of seed 0).
        on_collision: ``"terminate"`` or ``"stay"``.
        step_penalty: reward subtracted on every non-goal step (>= 0).
        turn_penalty: reward subtracted on every change of direction (>= 0).
        observe_heading: add the heading channel to the observation.
        encoding: the observation encoding, one of `ENCODINGS`.
        render_mode: ``"ansi"``, ``"rgb_array"``, ``"human"`` (a matplotlib window, drawn again after every
            `reset` and `step`) or None.
        cell_pixels: side of one cell in ``rgb_array`` images, in pixels.
        n_movers: number of moving obstacles (0: the static map).
        mover_rule: ``"patrol"`` or ``"random"`` (`envs.movers.MOVER_RULES`).
        view: ``"full"`` (the whole grid) or ``{"radius": r}`` (the egocentric window and the goal's offset).
    """

    metadata = {"render_modes": ["ansi", "rgb_array", "human"], "render_fps": 8}
    #: The ``map=`` form of a map drawn afresh at each reset (its groups: the sizes, then the density).
    _RANDOM_DRAW = RANDOM_DRAW

    def __init__(
        self,
        map: GridMap | str | Path = "m1",  # noqa: A002 - the public keyword of gymnasium.make
        on_collision: Literal["terminate", "stay"] = "terminate",
        step_penalty: float = 0.0,
        turn_penalty: float = 0.0,
        observe_heading: bool = False,
        encoding: Literal["codes", "binary", "onehot"] = "codes",
        render_mode: str | None = None,
        cell_pixels: int = 16,
        n_movers: int = 0,
        mover_rule: Literal["patrol", "random"] = "patrol",
        view: str | dict[str, int] = "full",
    ) -> None:
        if on_collision not in COLLISION_MODES:
            raise ValueError(f"on_collision must be one of {COLLISION_MODES}, got {on_collision!r}")
        if not (0 <= step_penalty < np.inf and 0 <= turn_penalty < np.inf):  # NaN fails both comparisons
            raise ValueError("step_penalty and turn_penalty must be >= 0 and finite")
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        if isinstance(n_movers, bool) or not isinstance(n_movers, int) or not 0 <= n_movers <= MAX_MOVERS:
            raise ValueError(f"n_movers must be a whole number from 0 to {MAX_MOVERS}, got {n_movers!r}")
        if mover_rule not in MOVER_RULES:
            raise ValueError(f"mover_rule must be one of {MOVER_RULES}, got {mover_rule!r}")
        self.radius = parse_view(view)
        draw = self._RANDOM_DRAW.match(map) if isinstance(map, str) else None
        #: (height, width, density) of a map drawn afresh at each reset (the sizes, then the density), or None for
        #: one fixed map.
        self.map_draw = (*(int(n) for n in draw.groups()[:-1]), float(draw.groups()[-1])) if draw else None
        try:
            grid = self._random_map(0) if self.map_draw else load_map(map)
        except MapError:
            raise
        except ValueError as exc:  # random_map's own checks (size, density): a bad map option
            raise MapError(f"{map}: {exc}.") from None
        self.n_movers = n_movers
        self.mover_rule = mover_rule
        self.movers = Movers(grid, n_movers, mover_rule, file_patrols(grid, map_text(map)) if n_movers else ())
        self.on_collision = on_collision
        self.step_penalty = float(step_penalty)
        self.turn_penalty = float(turn_penalty)
        self.observe_heading = bool(observe_heading)
        self.encoding = encoding
        self.render_mode = render_mode
        self.cell_pixels = int(cell_pixels)
        self.action_space = spaces.Discrete(len(grid.moves))
        self._use_map(grid)
        planes = (self._base.shape[0] if self._base.ndim > grid.obstacles.ndim else 1) + self.observe_heading
        if self.radius is None:
            shape = (planes, *self.grid.shape) if planes > 1 else self.grid.shape
        else:
            axes = grid.obstacles.ndim
            shape = (planes + axes, *(2 * self.radius + 1,) * axes)
        low = -1.0 if encoding == "codes" or self.radius is not None else 0.0
        self.observation_space = spaces.Box(low, 1.0, shape=shape, dtype=np.float32)
        self.position: Cell = self.grid.start
        self.heading: int | None = None
        self.steps = 0
        self.turns = 0
        self._window: Any = None

    def _random_map(self, seed: int) -> GridMap:
        """The map of ``map_draw`` drawn with ``seed`` (`random_map`)."""
        return random_map(*self.map_draw, seed=seed)

    def _use_map(self, grid: GridMap) -> None:
        """Make ``grid`` the map of the episodes to come (its observation background, free cells, movers)."""
        self.grid = grid
        self.movers.grid = grid
        self._base = self._background(grid, self.encoding, self.n_movers > 0)
        self._free = ~grid.obstacles
        n_planes = (self._base.shape[0] if self._base.ndim > grid.obstacles.ndim else 1) + self.observe_heading
        self._pad = np.zeros(n_planes, dtype=np.float32)  # what a cell outside the map reads as in a window
        self._pad[0] = 1.0 if self.encoding == "onehot" else PLANE_VALUES[self.encoding][1]

    @property
    def mover_schedule(self) -> np.ndarray | None:
        """The movers' cells over one period, (period, n_movers, 2), when every episode's are the same (patrols
        from the map file, on a fixed map); None otherwise. Without movers, an empty (1, 0, 2) schedule."""
        if self.map_draw is not None and self.n_movers:
            return None
        return self.movers.schedule

    @staticmethod
    def _background(grid: GridMap, encoding: str = "codes", movers: bool = False) -> np.ndarray:
        """The observation without the agent: (H, W) for the one-plane encodings, (3, H, W) for ``onehot`` (4 with
        ``movers``, the mover plane empty)."""
        if encoding == "onehot":
            base = np.zeros((3 + movers, *grid.shape), dtype=np.float32)
            base[ONEHOT_OBSTACLE][grid.obstacles] = 1.0
            base[ONEHOT_GOAL][grid.goal] = 1.0
            return base
        free, obstacle, goal, _ = PLANE_VALUES[encoding]
        base = np.where(grid.obstacles, obstacle, free).astype(np.float32)
        base[grid.goal] = goal
        return base

    def observation_at(self, cell: Cell, heading: int | None = None,
                       movers: Sequence[Cell] | np.ndarray = ()) -> np.ndarray:
        """The observation with the agent at ``cell`` heading ``heading`` and movers on the cells ``movers``
        (a fresh array)."""
        axes = self.grid.obstacles.ndim
        if not self.observe_heading and self._base.ndim == axes and self.radius is None and not len(movers):
            obs = self._base.copy()  # the common case, kept to one copy per step
            obs[cell] = PLANE_VALUES[self.encoding][3]
            return obs
        planes = self._base if self._base.ndim > axes else self._base[None]
        obs = np.zeros((len(planes) + self.observe_heading, *self.grid.shape), dtype=np.float32)
        obs[: len(planes)] = planes
        for mover in movers:
            if self.encoding == "onehot":
                obs[ONEHOT_MOVER][tuple(mover)] = 1.0
            else:
                obs[0][tuple(mover)] = MOVER_VALUES[self.encoding]
        if self.encoding == "onehot":
            obs[ONEHOT_AGENT][cell] = 1.0
        else:
            obs[0][cell] = PLANE_VALUES[self.encoding][3]
        if self.observe_heading:
            obs[-1][cell] = 0.0 if heading is None or heading == NO_HEADING else (heading + 1) / len(self.grid.moves)
        if self.radius is not None and axes == 2:
            return egocentric(obs, self._pad, cell, self.grid.goal, self.radius)
        if self.radius is not None:
            return egocentric_nd(obs, self._pad, cell, self.grid.goal, self.radius)
        return obs if len(obs) > 1 else obs[0]

    def _observe(self) -> np.ndarray:
        return self.observation_at(self.position, self.heading, self.movers.cells if self.n_movers else ())

    def _info(self, success: bool = False, collision: bool = False) -> dict[str, Any]:
        heading = NO_HEADING if self.heading is None else self.heading
        info = {"position": self.position, "heading": heading, "steps": self.steps, "turns": self.turns,
                "is_success": success, "collision": collision}
        if self.n_movers:
            info["movers"] = list(self.movers.cells)
            schedule = self.mover_schedule
            if schedule is not None:  # where the movers are in their common period: the rest of the state
                info["phase"] = self.steps % len(schedule)
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if self.map_draw is not None:
            try:
                grid = self._random_map(int(self.np_random.integers(2**63 - 1)))
            except ValueError as exc:  # no solvable draw in random_map's tries: a density too high for this size
                sizes = "x".join(str(n) for n in self.map_draw[:-1])
                raise MapError(f"random:{sizes}:{self.map_draw[-1]}: {exc} at this reset; lower the density.") from None
            self._use_map(grid)
        if self.n_movers:
            self.movers.reset(self.np_random)
        self.position = self.grid.start
        self.heading = None
        self.steps = 0
        self.turns = 0
        if self.render_mode == "human":  # Gymnasium's convention: a human-mode env draws itself at each change
            self.render()
        return self._observe(), self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One move: `_move`'s (observation, reward, terminated, truncated, info); in ``human`` mode the new
        state is then drawn (`render`), as Gymnasium expects of that mode."""
        result = self._move(action)
        if self.render_mode == "human":
            self.render()
        return result

    def _move(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        """The move ``action`` from the current cell: a collision (reward -1 - step_penalty; the episode ends
        when ``on_collision`` is ``terminate``), or the new cell (reward 1 at the goal, else -step_penalty, less
        turn_penalty for a change of heading)."""
        action = int(action)
        target, wall = self._target(action)
        self.steps += 1
        if self.n_movers:  # a collision too: moving into a mover's cell (a swap included), or one moving into ours
            wall = wall or target in self.movers.cells
            end = self.position if wall else target
            wall = end in self.movers.advance(self.steps, end, self.np_random) or wall
        if wall:
            terminated = self.on_collision == "terminate"
            return self._observe(), -1.0 - self.step_penalty, terminated, False, self._info(collision=True)
        reward = 0.0
        if self.heading is not None and action != self.heading:
            self.turns += 1
            reward -= self.turn_penalty
        self.heading = action
        self.position = target
        success = self.position == self.grid.goal
        reward += 1.0 if success else -self.step_penalty
        return self._observe(), reward, success, False, self._info(success=success)

    def _target(self, action: int) -> tuple[tuple[int, ...], bool]:
        """The cell ``action`` leads to from the current one, and whether it is an obstacle or off the map."""
        d_row, d_col = MOVES[action]
        row, col = self.position[0] + d_row, self.position[1] + d_col
        return (row, col), not (0 <= row < self._free.shape[0] and 0 <= col < self._free.shape[1]
                                and self._free[row, col])

    def action_masks(self) -> np.ndarray:
        """Bool array of the 4 actions, True where the move leads into a free cell that no mover occupies now
        (sb3-contrib convention); when movers occupy every free neighbour, True for every free neighbour (all
        moves collide then, and a mask with no move allowed breaks the maskable learners)."""
        row, col = self.position
        cells = [(row + d_row, col + d_col) for d_row, d_col in MOVES]
        free = np.array([self.grid.is_free(cell) for cell in cells])
        if not self.n_movers:
            return free
        clear = free & np.array([cell not in self.movers.cells for cell in cells])
        return clear if clear.any() else free

    def render(self) -> str | np.ndarray | None:
        if self.render_mode == "ansi":
            return self._render_text()
        if self.render_mode == "rgb_array":
            return self._render_rgb()
        if self.render_mode == "human":
            self._render_human()
        return None

    def _render_text(self) -> str:
        rows = []
        for r in range(self.grid.height):
            row = []
            for c in range(self.grid.width):
                if (r, c) == self.position:
                    row.append("A")
                elif self.n_movers and (r, c) in self.movers.cells:
                    row.append("M")
                elif (r, c) == self.grid.goal:
                    row.append("G")
                else:
                    row.append("#" if self.grid.obstacles[r, c] else ".")
            rows.append("".join(row))
        return "\n".join(rows) + "\n"

    def _render_rgb(self) -> np.ndarray:
        colours = np.empty((*self.grid.shape, 3), dtype=np.uint8)
        colours[:] = _COLOURS["free"]
        colours[self.grid.obstacles] = _COLOURS["obstacle"]
        colours[self.grid.goal] = _COLOURS["goal"]
        for mover in self.movers.cells if self.n_movers else ():
            colours[mover] = _COLOURS["mover"]
        colours[self.position] = _COLOURS["agent"]
        image = np.repeat(np.repeat(colours, self.cell_pixels, axis=0), self.cell_pixels, axis=1)
        image[:: self.cell_pixels, :] = _COLOURS["grid"]
        image[:, :: self.cell_pixels] = _COLOURS["grid"]
        return image

    def _render_human(self) -> None:
        import matplotlib.pyplot as plt  # only when a person watches

        if self._window is None:
            plt.ion()
            _, ax = plt.subplots()
            self._window = ax.imshow(self._render_rgb())
            ax.set_axis_off()
        else:
            self._window.set_data(self._render_rgb())
        plt.pause(1.0 / self.metadata["render_fps"])

    def close(self) -> None:
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window.figure)
            self._window = None
