"""Building the configured environment, and turning what can go wrong into a `ConfigError`.

Environments only: the checks of the machine and of the learner before a run (`harness.run.preflight`) build on
this module, not it on them.

An ``env.id`` must name an environment registered after ``import envs`` (or after importing a module the user
listed with ``--gym-packages``): Gymnasium's ``module:id`` form would import ``module`` first, so a config could
run code; the id is looked up in the registry, and refused there, before ``gymnasium.make`` sees it.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Sequence

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec, load_env_creator

import envs  # noqa: F401 - registers the GridNav environments
from envs import GridNavEnv, MapError
from envs.continuous import ContinuousNavEnv
from envs.coverage import CoverageEnv
from envs.wrappers import PotentialShaping
from harness.config.errors import ConfigError, close_keys
from harness.config.schema import ExperimentConfig

#: Keywords ``gymnasium.make`` takes itself (``max_episode_steps``, ``disable_env_checker``); the rest go to the env.
MAKE_KEYWORDS = frozenset(p for p in inspect.signature(gym.make).parameters if p not in ("id", "kwargs"))


def import_gym_packages(modules: Sequence[str]) -> None:
    """Import the modules a user named with ``--gym-packages`` (for the environments they register)."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise ConfigError("--gym-packages", name, f"cannot import it ({exc.__class__.__name__}: {exc}).") from None


def registered_spec(env_id: str, source: str) -> EnvSpec:
    """The registry entry of ``env_id``; `ConfigError` for an id nobody registered (nothing is imported)."""
    spec = gym.registry.get(env_id)
    if spec is None:
        hint = " (the module:id form is not taken; list the module with --gym-packages)" if ":" in env_id else ""
        raise ConfigError(source, "env.id", f"unknown environment id {env_id!r}{hint}; registered GridNav ids: "
                          f"{sorted(k for k in gym.registry if k.startswith('GridNav'))}.")
    return spec


def check_env_kwargs(config: ExperimentConfig, spec: EnvSpec, source: str) -> None:
    """Check ``env.kwargs`` against the env class's signature and ``gymnasium.make``'s own keywords."""
    creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
    if not (isinstance(creator, type) and issubclass(creator, GridNavEnv | ContinuousNavEnv | CoverageEnv)):
        raise ConfigError(source, "env.id", f"{config.env.id!r} is not a GridNav environment.")
    given = config.env.kwargs
    env_kwargs = {k: v for k, v in {**spec.kwargs, **given}.items() if k not in MAKE_KEYWORDS}
    signature = inspect.signature(creator)
    try:
        signature.bind(**env_kwargs)
    except TypeError:  # every GridNavEnv parameter has a default, so only a name it does not take gets here
        unknown = [k for k in given if k not in signature.parameters and k not in MAKE_KEYWORDS]
        key = f"env.kwargs.{unknown[0]}" if unknown else "env.kwargs"
        raise ConfigError(source, key, f"{config.env.id} does not take this option"
                          f"{close_keys(key, signature.parameters) if unknown else '.'}") from None


def make_env(config: ExperimentConfig, source: str = "config") -> gym.Env:
    """``gymnasium.make(config.env.id, **config.env.kwargs)``, shaped if ``aids.shaping``; bad ids, options and
    maps become `ConfigError`."""
    spec = registered_spec(config.env.id, source)
    check_env_kwargs(config, spec, source)
    limit = {} if config.env.max_episode_steps is None else {"max_episode_steps": config.env.max_episode_steps}
    try:
        env = gym.make(spec, **limit, **config.env.kwargs)
    except MapError as exc:
        raise ConfigError(source, "env.kwargs.map", str(exc)) from None
    except TypeError as exc:  # an option it takes, given a value of the wrong type
        raise ConfigError(source, "env.kwargs", f"an option has a value of the wrong type ({exc}).") from None
    except ValueError as exc:
        named = [k for k in config.env.kwargs if str(exc).startswith(k)]
        key = f"env.kwargs.{named[0]}" if named else "env.kwargs"
        raise ConfigError(source, key, f"{exc}.") from None
    if config.aids.shaping:
        env = PotentialShaping(env, gamma=config.gamma, scale=config.aids.shaping_scale)
    return env
