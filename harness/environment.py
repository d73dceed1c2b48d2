"""Building the configured environment, and turning what can go wrong into a `ConfigError`."""

from __future__ import annotations

import re

import gymnasium as gym

import envs  # noqa: F401 - registers the GridNav environments
from envs import GridNavEnv, MapError
from envs.wrappers import PotentialShaping
from harness.config import ExperimentConfig
from harness.errors import ConfigError


def make_env(config: ExperimentConfig, source: str = "config") -> gym.Env:
    """``gymnasium.make(config.env.id, **config.env.kwargs)``, shaped if ``aids.shaping``; bad ids, options and
    maps become `ConfigError`."""
    limit = {} if config.env.max_episode_steps is None else {"max_episode_steps": config.env.max_episode_steps}
    try:
        env = gym.make(config.env.id, **limit, **config.env.kwargs)
    except gym.error.Error as exc:
        raise ConfigError(source, "env.id", f"unknown environment id {config.env.id!r} ({exc}).") from None
    except MapError as exc:
        raise ConfigError(source, "env.kwargs.map", str(exc)) from None
    except TypeError as exc:
        match = re.search(r"unexpected keyword argument '(\w+)'", str(exc))
        if match is None:  # an option it takes, given a value of the wrong type
            raise ConfigError(source, "env.kwargs", f"an option has a value of the wrong type ({exc}).") from None
        key = f"env.kwargs.{match.group(1)}"
        raise ConfigError(source, key, f"{config.env.id} does not take this option.") from None
    except ValueError as exc:
        named = [k for k in config.env.kwargs if str(exc).startswith(k)]
        key = f"env.kwargs.{named[0]}" if named else "env.kwargs"
        raise ConfigError(source, key, f"{exc}.") from None
    if not isinstance(env.unwrapped, GridNavEnv):
        env.close()
        raise ConfigError(source, "env.id", f"{config.env.id!r} is not a GridNav environment.")
    if config.aids.shaping:
        env = PotentialShaping(env, gamma=config.gamma, scale=config.aids.shaping_scale)
    return env


def check_env_config(config: ExperimentConfig, source: str = "config") -> None:
    """Build the environment once and close it, so that a bad option fails before any run folder exists."""
    make_env(config, source).close()
