"""The final policy of a run on held-out maps: the ``evaluation:`` section's episodes.

For each map of ``evaluation.maps`` (`harness.config.heldout`) the run's saved model plays
``evaluation.episodes`` greedy episodes (`harness.run.play.greedy_episode`, episode k reset with seed run seed + k) in
the run's environment with ``map`` replaced. Per map:

- ``success_rate``: the share of episodes that reach the goal;
- ``length_ratio``: the mean over successful episodes of steps / the optimum's path length (1.0 is optimal),
  the optimum by `envs.planning.env_optimum`, or with patrols chosen at reset the space-time optimum of that
  episode's patrols; with random movers the static optimum, a lower bound (``lower_bound: true``);
- ``collisions``: the episodes that ended in a collision (a wall or a mover).

The run's summary (``summary.json``) records them under ``evaluation``, with the pooled ``success_rate`` (all
episodes of all maps), ``length_ratio`` (mean over the maps with a success) and ``collisions`` (sum).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from envs.movers import patrol_schedule
from envs.planning import dynamic_optimum, env_optimum
from harness.config.errors import ConfigError
from harness.config.heldout import EvaluationConfig
from harness.config.learner_table import ALGORITHMS
from harness.config.schema import ExperimentConfig
from harness.core.environment import make_env
from harness.run.play import greedy_episode, load_run


def with_map(config: ExperimentConfig, spec: str) -> ExperimentConfig:
    """``config`` with ``env.kwargs.map`` set to ``spec`` (nothing else changes)."""
    env = config.env.model_copy(update={"kwargs": {**config.env.kwargs, "map": spec}})
    return config.model_copy(update={"env": env})


def check_evaluation(config: ExperimentConfig, shape: tuple[int, ...], source: str) -> None:
    """Refuse, before training, an evaluation the run could not do: a tabular learner (its state is a cell of
    its own map) or a map whose observation has another shape than the training map's (``view: full`` on maps of
    another size)."""
    if config.evaluation is None:
        return
    if not ALGORITHMS[config.algo].sb3 and config.algo != "dqn":
        raise ConfigError(source, "evaluation", f"{config.algo} learns a table over the cells of its own map; "
                          "only a learner with a network can be evaluated on other maps.")
    from harness.run.map_checks import check_map_bounds

    for spec in config.evaluation.maps:
        try:
            env = make_env(with_map(config, spec), source)
        except ConfigError as exc:  # the map is the one thing changed: a map error is the evaluation map's
            if exc.key != "env.kwargs.map":
                raise
            raise ConfigError(source, "evaluation.maps", exc.problem) from None
        try:
            check_map_bounds(env.unwrapped, source, "evaluation.maps")
            if env.observation_space.shape != shape:
                raise ConfigError(source, "evaluation.maps", f"{spec!r} gives observations of shape "
                                  f"{env.observation_space.shape}, the training map {shape}; use env.kwargs.view: "
                                  "{radius: r} to judge a policy on maps of another size.")
        finally:
            env.close()


def _episode_optimum(env: Any, fixed: dict[str, Any]) -> dict[str, Any]:
    """The optimum of the episode just played: ``fixed`` unless its patrols were chosen at reset."""
    unwrapped = env.unwrapped
    if unwrapped.n_movers and unwrapped.mover_rule == "patrol" and unwrapped.mover_schedule is None:
        return dynamic_optimum(unwrapped.grid, patrol_schedule(unwrapped.movers.patrols))
    return fixed


def evaluate_map(model: Any, config: ExperimentConfig, spec: str, episodes: int) -> dict[str, Any]:
    """The model's greedy episodes on one map: success rate, mean length over the optimum, collisions."""
    env = make_env(with_map(config, spec), spec)
    try:
        fixed = env_optimum(env.unwrapped)
        successes, ratios, collisions, bound = 0, [], 0, bool(fixed.get("lower_bound", False))
        for k in range(episodes):
            episode = greedy_episode(model, env, seed=int(config.seed) + k)
            best = _episode_optimum(env, fixed)
            collisions += episode.outcome == "collision"
            if episode.outcome == "goal":
                successes += 1
                if best["path_length"] > 0:
                    ratios.append(episode.steps / best["path_length"])
    finally:
        env.close()
    return {"map": spec, "episodes": episodes, "success_rate": successes / episodes,
            "length_ratio": float(np.mean(ratios)) if ratios else None, "collisions": collisions,
            "optimum": fixed["path_length"], "lower_bound": bound}


def evaluate_run(run_dir: str | Path, evaluation: EvaluationConfig) -> dict[str, Any]:
    """Every held-out map of ``evaluation`` for the trained model in ``run_dir`` (see the module docstring)."""
    model, env, config = load_run(run_dir)
    env.close()
    maps = [evaluate_map(model, config, spec, evaluation.episodes) for spec in evaluation.maps]
    ratios = [m["length_ratio"] for m in maps if m["length_ratio"] is not None]
    return {"episodes": evaluation.episodes, "maps": maps,
            "success_rate": float(np.mean([m["success_rate"] for m in maps])),
            "length_ratio": float(np.mean(ratios)) if ratios else None,
            "collisions": int(sum(m["collisions"] for m in maps))}
