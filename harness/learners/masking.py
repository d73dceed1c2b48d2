"""Action masks from observations: which of the 4 moves (6 on a voxel map) lead into a free cell.

The paper assumes "the robot can detect any and all nearby impediments"; the observation grid holds exactly
that, so the mask is a pure function of the observation and needs no extra storage in the replay buffer. It
equals ``GridNavEnv.action_masks()`` (sb3-contrib's convention) for the same state, in every observation encoding
(`envs.gridnav.ENCODINGS`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812

from envs.gridmap import MOVES, moves_for
from envs.gridnav import MOVER_VALUES, ONEHOT_AGENT, ONEHOT_MOVER, ONEHOT_OBSTACLE, PLANE_VALUES


def agent_and_obstacles(observations: torch.Tensor, encoding: str = "codes",
                        movers: bool = False, axes: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """Bool (batch, H, W) planes of the agent's cell and of the obstacles, for observations of ``encoding``:
    (batch, H, W), or (batch, planes, H, W) with the heading channel, the one-hot planes or an egocentric window
    (``view``); with ``movers``, the cells movers hold count as obstacles (a move into one is a collision). On a
    voxel map (``axes=3``) every plane is (floors, H, W) alike."""
    if encoding == "onehot":
        blocked = observations[:, ONEHOT_OBSTACLE] > 0.5
        if movers:
            blocked = blocked | (observations[:, ONEHOT_MOVER] > 0.5)
        return observations[:, ONEHOT_AGENT] > 0.5, blocked
    grid = observations[:, 0] if observations.dim() == axes + 2 else observations
    _, obstacle, _, agent = PLANE_VALUES[encoding]
    blocked = grid == obstacle
    if movers:
        blocked = blocked | (grid == MOVER_VALUES[encoding])
    return grid == agent, blocked


def action_masks(observations: torch.Tensor, encoding: str = "codes", movers: bool = False,
                 axes: int = 2) -> torch.Tensor:
    """Bool (batch, 4) masks, True where a move is into a free cell (see `agent_and_obstacles` for the shapes);
    with ``movers``, a free cell no mover holds, unless movers block every free move: then only the walls are
    masked, as in ``GridNavEnv.action_masks()`` (a learner always has a move to take). On a voxel map
    (``axes=3``), (batch, 6) masks of its six moves."""
    masks = _masks if axes == 2 else _masks_nd
    walls = masks(*agent_and_obstacles(observations, encoding, axes=axes))
    if not movers:
        return walls
    around = masks(*agent_and_obstacles(observations, encoding, movers=True, axes=axes))
    return torch.where(around.any(dim=1, keepdim=True), around, walls)


def _masks(agent_plane: torch.Tensor, obstacles: torch.Tensor) -> torch.Tensor:
    batch, _, width = obstacles.shape
    agent = agent_plane.flatten(1).to(torch.float32).argmax(dim=1)
    rows, cols = agent // width + 1, agent % width + 1  # +1: coordinates in the padded grid
    padded = F.pad(obstacles, (1, 1, 1, 1), value=True)
    index = torch.arange(batch)
    return torch.stack([~padded[index, rows + dr, cols + dc] for dr, dc in MOVES], dim=1)


def _masks_nd(agent_plane: torch.Tensor, obstacles: torch.Tensor) -> torch.Tensor:
    """`_masks` on (batch, *shape) planes of any number of axes, the moves of `envs.gridmap.moves_for`."""
    shape = obstacles.shape[1:]
    flat = agent_plane.flatten(1).to(torch.float32).argmax(dim=1)
    coords = torch.stack(torch.unravel_index(flat, shape), dim=1) + 1  # +1: coordinates in the padded grid
    padded = F.pad(obstacles, (1, 1) * len(shape), value=True)
    index = torch.arange(obstacles.shape[0])
    return torch.stack([~padded[(index, *(coords + torch.tensor(move)).unbind(1))]
                        for move in moves_for(len(shape))], dim=1)
