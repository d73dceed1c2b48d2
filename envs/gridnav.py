"""The grid-navigation environment of the paper (sections 3.4-3.6)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.gridmap import MOVES, Cell, GridMap, load_map

#: Cell codes of the observation grid (the default ``encoding="codes"``).
FREE = 0.0
OBSTACLE = -1.0
GOAL = 0.5
AGENT = 1.0

ACTION_NAMES = ("up", "down", "left", "right")
COLLISION_MODES = ("terminate", "stay")

#: Observation encodings (``encoding=``), see the class docstring.
#: ``codes``: one plane, free 0, obstacle -1, goal 0.5, agent 1 (ours since the first round).
#: ``binary``: one plane, free 1, obstacle 0, agent 0.5, goal unmarked (1, as free): the Keras "qmaze" tutorials'.
#: ``onehot``: three 0/1 planes, obstacle, goal, agent.
ENCODINGS = ("codes", "binary", "onehot")
#: (free, obstacle, goal, agent) cell values of the one-plane encodings.
PLANE_VALUES = {"codes": (FREE, OBSTACLE, GOAL, AGENT), "binary": (1.0, 0.0, 1.0, 0.5)}
#: Plane index of the obstacle, goal and agent planes of ``onehot``.
ONEHOT_OBSTACLE, ONEHOT_GOAL, ONEHOT_AGENT = 0, 1, 2

_COLOURS = {  # RGB for rgb_array rendering
    "free": (255, 255, 255),
    "obstacle": (40, 40, 40),
    "goal": (46, 160, 67),
    "agent": (31, 119, 180),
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

    ## Rewards
    +1 on reaching the goal, -1 on moving into an obstacle or off the grid, 0 otherwise (paper Eq. 4).
    Optional ``step_penalty`` is subtracted on every step that does not reach the goal, and
    ``turn_penalty`` on every move that changes direction. Both default to 0 (the paper's reward).

    ## Termination
    ``terminated`` on reaching the goal (``info["is_success"] = True``) and, with
    ``on_collision="terminate"`` (the default, the paper's reset on collision), on a collision
    (``info["collision"] = True``). With ``on_collision="stay"`` the robot stays where it was and the
    episode goes on. ``truncated`` only comes from the time limit (``max_episode_steps``).

    ``info`` always holds ``position`` (row, col), ``heading`` (the last move's action, None before the first),
    ``steps`` and ``turns`` so far, ``is_success`` and ``collision``; a turn is a move whose direction differs
    from the previous move's.

    ## Registered Configurations
    - ``GridNav-M1-v0``: map M1 (9x9), ``max_episode_steps=1000``.
    - ``GridNav-M2-v0``: map M2 (11x11), ``max_episode_steps=1000``.
    - ``GridNav-v0``: any map via ``map=`` (a file path or the map text), ``max_episode_steps=1000``.

    Args:
        map: the map: a `GridMap`, a built-in name (``"m1"``, ``"m2"``), a file path or map text.
        on_collision: ``"terminate"`` or ``"stay"``.
        step_penalty: reward subtracted on every non-goal step (>= 0).
        turn_penalty: reward subtracted on every change of direction (>= 0).
        observe_heading: add the heading channel to the observation.
        encoding: the observation encoding, one of `ENCODINGS`.
        render_mode: ``"ansi"``, ``"rgb_array"``, ``"human"`` or None.
        cell_pixels: side of one cell in ``rgb_array`` images, in pixels.
    """

    metadata = {"render_modes": ["ansi", "rgb_array", "human"], "render_fps": 8}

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
    ) -> None:
        if on_collision not in COLLISION_MODES:
            raise ValueError(f"on_collision must be one of {COLLISION_MODES}, got {on_collision!r}")
        if not (0 <= step_penalty < np.inf and 0 <= turn_penalty < np.inf):  # NaN fails both comparisons
            raise ValueError("step_penalty and turn_penalty must be >= 0 and finite")
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.grid = load_map(map)
        self.on_collision = on_collision
        self.step_penalty = float(step_penalty)
        self.turn_penalty = float(turn_penalty)
        self.observe_heading = bool(observe_heading)
        self.encoding = encoding
        self.render_mode = render_mode
        self.cell_pixels = int(cell_pixels)
        self.action_space = spaces.Discrete(4)
        self._base = self._background(self.grid, encoding)
        planes = (self._base.shape[0] if self._base.ndim == 3 else 1) + self.observe_heading
        shape = (planes, *self.grid.shape) if planes > 1 else self.grid.shape
        low = -1.0 if encoding == "codes" else 0.0
        self.observation_space = spaces.Box(low, 1.0, shape=shape, dtype=np.float32)
        self._free = ~self.grid.obstacles
        self.position: Cell = self.grid.start
        self.heading: int | None = None
        self.steps = 0
        self.turns = 0
        self._window: Any = None

    @staticmethod
    def _background(grid: GridMap, encoding: str = "codes") -> np.ndarray:
        """The observation without the agent: (H, W) for the one-plane encodings, (3, H, W) for ``onehot``."""
        if encoding == "onehot":
            base = np.zeros((3, *grid.shape), dtype=np.float32)
            base[ONEHOT_OBSTACLE][grid.obstacles] = 1.0
            base[ONEHOT_GOAL][grid.goal] = 1.0
            return base
        free, obstacle, goal, _ = PLANE_VALUES[encoding]
        base = np.where(grid.obstacles, obstacle, free).astype(np.float32)
        base[grid.goal] = goal
        return base

    def observation_at(self, cell: Cell, heading: int | None = None) -> np.ndarray:
        """The observation with the agent at ``cell`` heading ``heading`` (a fresh array)."""
        if not self.observe_heading and self._base.ndim == 2:  # the common case, kept to one copy per step
            obs = self._base.copy()
            obs[cell] = PLANE_VALUES[self.encoding][3]
            return obs
        planes = self._base if self._base.ndim == 3 else self._base[None]
        obs = np.zeros((len(planes) + self.observe_heading, *self.grid.shape), dtype=np.float32)
        obs[: len(planes)] = planes
        if self.encoding == "onehot":
            obs[ONEHOT_AGENT][cell] = 1.0
        else:
            obs[0][cell] = PLANE_VALUES[self.encoding][3]
        if self.observe_heading:
            obs[-1][cell] = 0.0 if heading is None else (heading + 1) / 4.0
        return obs if len(obs) > 1 else obs[0]

    def _info(self, success: bool = False, collision: bool = False) -> dict[str, Any]:
        return {"position": self.position, "heading": self.heading, "steps": self.steps, "turns": self.turns,
                "is_success": success, "collision": collision}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.position = self.grid.start
        self.heading = None
        self.steps = 0
        self.turns = 0
        return self.observation_at(self.position, self.heading), self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        action = int(action)
        d_row, d_col = MOVES[action]
        row, col = self.position[0] + d_row, self.position[1] + d_col
        self.steps += 1
        if not (0 <= row < self._free.shape[0] and 0 <= col < self._free.shape[1] and self._free[row, col]):
            terminated = self.on_collision == "terminate"
            return (self.observation_at(self.position, self.heading), -1.0 - self.step_penalty, terminated, False,
                    self._info(collision=True))
        reward = 0.0
        if self.heading is not None and action != self.heading:
            self.turns += 1
            reward -= self.turn_penalty
        self.heading = action
        self.position = (row, col)
        success = self.position == self.grid.goal
        reward += 1.0 if success else -self.step_penalty
        return self.observation_at(self.position, self.heading), reward, success, False, self._info(success=success)

    def action_masks(self) -> np.ndarray:
        """Bool array of the 4 actions, True where the move leads into a free cell (sb3-contrib convention)."""
        row, col = self.position
        mask = np.zeros(4, dtype=bool)
        for action, (d_row, d_col) in enumerate(MOVES):
            mask[action] = self.grid.is_free((row + d_row, col + d_col))
        return mask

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
