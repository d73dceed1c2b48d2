"""Action masks from observations: which of the 4 moves lead into a free cell.

The paper assumes "the robot can detect any and all nearby impediments"; the observation grid holds exactly
that, so the mask is a pure function of the observation and needs no extra storage in the replay buffer. It
equals ``GridNavEnv.action_masks()`` (sb3-contrib's convention) for the same state, in every observation encoding
(`envs.gridnav.ENCODINGS`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812

from envs.gridmap import MOVES
from envs.gridnav import ONEHOT_AGENT, ONEHOT_OBSTACLE, PLANE_VALUES


def agent_and_obstacles(observations: torch.Tensor, encoding: str = "codes") -> tuple[torch.Tensor, torch.Tensor]:
    """Bool (batch, H, W) planes of the agent's cell and of the obstacles, for observations of ``encoding``:
    (batch, H, W), or (batch, planes, H, W) with the heading channel or the one-hot planes."""
    if encoding == "onehot":
        return observations[:, ONEHOT_AGENT] > 0.5, observations[:, ONEHOT_OBSTACLE] > 0.5
    grid = observations[:, 0] if observations.dim() == 4 else observations
    _, obstacle, _, agent = PLANE_VALUES[encoding]
    return grid == agent, grid == obstacle


def action_masks(observations: torch.Tensor, encoding: str = "codes") -> torch.Tensor:
    """Bool (batch, 4) masks, True where a move is into a free cell (see `agent_and_obstacles` for the shapes)."""
    agent_plane, obstacles = agent_and_obstacles(observations, encoding)
    batch, _, width = obstacles.shape
    agent = agent_plane.flatten(1).to(torch.float32).argmax(dim=1)
    rows, cols = agent // width + 1, agent % width + 1  # +1: coordinates in the padded grid
    padded = F.pad(obstacles, (1, 1, 1, 1), value=True)
    index = torch.arange(batch)
    return torch.stack([~padded[index, rows + dr, cols + dc] for dr, dc in MOVES], dim=1)
