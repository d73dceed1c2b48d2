"""Voxel worlds: the grid-navigation task in three dimensions (the paper's next step of a robot planning its
moves in 3-D space among moving obstacles).

`voxels` holds the map format (floors in one file, ``---`` between them) and `random_voxels`; `env` the
environment `GridNav3DEnv`, registered by ``import envs`` as ``GridNav3D-M1-v0``, ``GridNav3D-M2-v0`` and
``GridNav3D-v0``. The planners of `envs.planning` and the movers of `envs.movers` work on voxel maps as on flat ones.
"""

from envs.world3d.env import ACTION_NAMES_3D, GridNav3DEnv
from envs.world3d.voxels import parse_voxels, random_voxels

__all__ = ["ACTION_NAMES_3D", "GridNav3DEnv", "parse_voxels", "random_voxels"]
