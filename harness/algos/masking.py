"""Action masks from observations: which of the 4 moves lead into a free cell.

The paper assumes "the robot can detect any and all nearby impediments"; the observation grid holds exactly
that, so the mask is a pure function of the observation and needs no extra storage in the replay buffer. It
equals ``GridNavEnv.action_masks()`` (sb3-contrib's convention) for the same state.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812

from envs.gridmap import MOVES
from envs.gridnav import AGENT, OBSTACLE


def action_masks(observations: torch.Tensor) -> torch.Tensor:
    """Bool (batch, 4) masks, True where a move is into a free cell, for observations (batch, H, W) or
    (batch, 2, H, W) (with the heading channel)."""
    grid = observations[:, 0] if observations.dim() == 4 else observations
    batch, _, width = grid.shape
    agent = (grid == AGENT).flatten(1).to(torch.float32).argmax(dim=1)
    rows, cols = agent // width + 1, agent % width + 1  # +1: coordinates in the padded grid
    padded = F.pad(grid, (1, 1, 1, 1), value=OBSTACLE)
    index = torch.arange(batch)
    return torch.stack([padded[index, rows + dr, cols + dc] != OBSTACLE for dr, dc in MOVES], dim=1)
