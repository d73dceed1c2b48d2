"""Grid-world environments of the paper, as Gymnasium environments, with their maps and planners.

``import envs`` registers ``GridNav-M1-v0``, ``GridNav-M2-v0`` and ``GridNav-v0`` (any map via ``map=``), and
their dynamic versions with moving obstacles ``GridNav-Dynamic-M1-v0``, ``GridNav-Dynamic-M2-v0`` and
``GridNav-Dynamic-v0``, and the continuous-action world on the same maps ``GridNav-Continuous-M1-v0``,
``GridNav-Continuous-M2-v0`` and ``GridNav-Continuous-v0`` (`envs.continuous`).
"""

from gymnasium.envs.registration import register, registry

from envs.gridmap import GridMap, MapError, builtin_map_path, load_map, parse_map, random_map
from envs.gridnav import GridNavEnv

__all__ = ["GridMap", "GridNavEnv", "MapError", "builtin_map_path", "load_map", "parse_map", "random_map"]

#: Default time limit of every registered configuration, in steps.
MAX_EPISODE_STEPS = 1000

_ENTRY_POINT = "envs.gridnav:GridNavEnv"
_REGISTERED = {
    "GridNav-M1-v0": {"map": "m1"},
    "GridNav-M2-v0": {"map": "m2"},
    # No default map: without ``map=`` GridNav-v0 is an error naming the option, not M1 under another name.
    "GridNav-v0": {"map": None},
    # The same maps with moving obstacles (2 patrols each, given by the map files).
    "GridNav-Dynamic-M1-v0": {"map": "m1-dynamic", "n_movers": 2},
    "GridNav-Dynamic-M2-v0": {"map": "m2-dynamic", "n_movers": 2},
    "GridNav-Dynamic-v0": {"map": None, "n_movers": 2},
}

for _env_id, _kwargs in _REGISTERED.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_ENTRY_POINT, kwargs=_kwargs, max_episode_steps=MAX_EPISODE_STEPS)

#: Time limit of the continuous-action configurations, in steps (of ``dt`` seconds each).
CONTINUOUS_MAX_EPISODE_STEPS = 500
_CONTINUOUS = {"GridNav-Continuous-M1-v0": {"map": "m1"}, "GridNav-Continuous-M2-v0": {"map": "m2"},
               "GridNav-Continuous-v0": {"map": None}}
for _env_id, _kwargs in _CONTINUOUS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point="envs.continuous.env:ContinuousNavEnv", kwargs=_kwargs,
                 max_episode_steps=CONTINUOUS_MAX_EPISODE_STEPS)

_ENTRY_POINT_3D = "envs.world3d.env:GridNav3DEnv"
_REGISTERED_3D = {
    "GridNav3D-M1-v0": {"map": "m1-3d"},
    "GridNav3D-M2-v0": {"map": "m2-3d"},
    "GridNav3D-v0": {"map": "m1-3d"},
}

for _env_id, _kwargs in _REGISTERED_3D.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_ENTRY_POINT_3D, kwargs=_kwargs, max_episode_steps=MAX_EPISODE_STEPS)

if "GridNav-Coverage-v0" not in registry:
    register(id="GridNav-Coverage-v0", entry_point="envs.coverage:CoverageEnv", kwargs={"map": "m1"},
             max_episode_steps=MAX_EPISODE_STEPS)
