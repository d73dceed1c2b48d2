"""Pre-flight checks: what ``harness check``, ``harness train`` and a sweep refuse before anything is written.

The machine (torch threads, memory for a replay buffer) and the learner (an SB3 class's constructor on the
configured environment) are checked here, by the learner's entry in `harness.algos.ALGORITHMS`, so that
`harness.environment` only builds environments and knows nothing of the algorithms. Stable-Baselines3 (and torch)
are imported only to check a config that names an SB3 learner or an evaluation: a sweep of the paper's DQN
checks its cells without them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from harness import limits, sections
from harness.algos import ALGORITHMS
from harness.config import ExperimentConfig
from harness.environment import make_env
from harness.errors import ConfigError


def check_threads(config: ExperimentConfig, source: str) -> None:
    """Refuse more torch threads than this process has CPU cores: they only slow torch down, and 10**5 of them
    crash it. A check of the machine, not of the config, so that a run folder made on a larger machine still
    loads (``harness report``) on a smaller one."""
    cores = limits.cpu_cores()
    if config.torch_threads > cores:
        raise ConfigError(source, "torch_threads", f"is {config.torch_threads} but this machine has {cores} CPU "
                          "cores for this process.")


def check_memory(config: ExperimentConfig, observation_shape: Sequence[int], source: str) -> None:
    """Refuse a run of a learner with a replay buffer (`harness.algos.Algorithm.replay_buffer`: the DQNs) whose
    buffer and networks (`limits.dqn_memory_bytes`) would take more than `limits.MEMORY_FRACTION` of this
    machine's memory, before anything is allocated."""
    if not ALGORITHMS[config.algo].replay_buffer:
        return  # a Q-table is 4 values per state, bounded by the map's size; on-policy buffers are n_steps long
    buffer_size = config.dqn.buffer_size if config.algo == "dqn" else \
        int(sections.default(config.algo, "buffer_size", config.section))
    need = limits.dqn_memory_bytes(observation_shape, buffer_size, config.policy.net_arch)
    have = limits.memory_bytes()
    if need > limits.MEMORY_FRACTION * have:
        network = limits.dqn_memory_bytes(observation_shape, 0, config.policy.net_arch)
        key = "policy.net_arch" if network > need / 2 else f"{config.algo}.buffer_size"  # blame the larger part
        raise ConfigError(source, key, f"the replay buffer and network would take about "
                          f"{limits.human_bytes(need)} (buffer_size {buffer_size}, net_arch "
                          f"{_short(config.policy.net_arch)}, observation {tuple(observation_shape)}); at most "
                          f"{limits.MEMORY_FRACTION:.0%} of this machine's {limits.human_bytes(have)} is allowed.")


def _short(values: Sequence[Any]) -> str:
    return str(list(values)) if len(values) <= 6 else f"[{', '.join(map(str, values[:6]))}, ...]"


def check_movers(env: Any, source: str) -> None:
    """Refuse training with movers that differ from episode to episode: the greedy evaluation after every
    episode (`harness.greedy`) enumerates the states cell x the movers' phase, which needs their trajectories
    known (patrols from the map file). Random movers can be judged by ``evaluation:`` episodes instead."""
    if getattr(env, "n_movers", 0) and env.mover_schedule is None:
        key = "env.kwargs.mover_rule" if env.mover_rule == "random" else "env.kwargs.n_movers"
        raise ConfigError(source, key, "training needs movers that are the same in every episode (mover_rule "
                          "patrol, one '; patrol:' line per mover in the map file, on a fixed map): the greedy "
                          "evaluation after each episode follows their known trajectories.")


def check_space_time(env: Any, source: str, key: str = "env.kwargs.map") -> None:
    """Refuse movers whose known schedule makes more greedy-evaluation states than
    `limits.MAX_SPACE_TIME_STATES` (free cells x the schedule's period x the headings observed): the greedy
    evaluation enumerates every state and the space-time planner searches the (cell, step) pairs, so the product
    bounds their time and memory (the period itself is bounded by the environment,
    `envs.movers.MAX_SCHEDULE_PERIOD`)."""
    schedule = getattr(env, "mover_schedule", None) if getattr(env, "n_movers", 0) else None
    if schedule is None:
        return
    cells, period, headings = len(env.grid.free_cells()), len(schedule), 5 if env.observe_heading else 1
    states = cells * period * headings
    if states > limits.MAX_SPACE_TIME_STATES:
        times = " x 5 headings" if headings > 1 else ""
        raise ConfigError(source, key, f"{env.grid.source}: its {cells} free cells at each of the {period} steps of "
                          f"the movers' common period{times} make {states} states; at most "
                          f"{limits.MAX_SPACE_TIME_STATES} are allowed (the greedy evaluation visits each, and the "
                          "space-time planner each (cell, step) pair): use a smaller map or patrols with a shorter "
                          "common period.")


def solvable_draws(height: int, width: int, density: float) -> int:
    """How many of `limits.DRAW_SAMPLE` maps drawn as `envs.random_map` draws them (each cell but S and G an
    obstacle with probability ``density``, from a generator seeded 0) have a path from S (top left) to G (bottom
    right), counting up to `limits.DRAW_SOLVABLE_NEEDED` at most (it stops there)."""
    from scipy import ndimage  # connected components in C: a thousand 316x316 draws in 2 s

    rng = np.random.default_rng(0)
    solvable = 0
    for _ in range(limits.DRAW_SAMPLE):
        obstacles = rng.random((height, width)) < density
        obstacles[0, 0] = obstacles[-1, -1] = False
        labels, _ = ndimage.label(~obstacles)  # 4-connected, as the robot moves
        solvable += bool(labels[0, 0] == labels[-1, -1])
        if solvable >= limits.DRAW_SOLVABLE_NEEDED:
            break
    return solvable


def check_random_draw(env: Any, source: str, key: str = "env.kwargs.map") -> None:
    """Refuse a map drawn at each reset (``random:HxW:DENSITY``) at a density where too few draws are solvable
    for every reset to find one (`limits.DRAW_SAMPLE`), before training meets a reset that finds none."""
    draw = getattr(env, "map_draw", None)
    if draw is None:
        return
    height, width, density = draw
    solvable = solvable_draws(height, width, density)
    if solvable < limits.DRAW_SOLVABLE_NEEDED:
        raise ConfigError(source, key, f"random:{height}x{width}:{density}: only {solvable} of "
                          f"{limits.DRAW_SAMPLE} maps drawn at this density have a path from S to G; at least "
                          f"{limits.DRAW_SOLVABLE_NEEDED} are needed for the draw at every reset (up to 1000 "
                          f"tries) to find one: lower the density ({limits.RELIABLE_DENSITY} or less draws "
                          "reliably on square maps of every size).")


def check_map_bounds(env: Any, source: str, key: str = "env.kwargs.map") -> None:
    """The checks of a map that its environment builds without complaint but a run could not use: the movers'
    (cell, step) pairs (`check_space_time`) and the density of maps drawn at reset (`check_random_draw`)."""
    check_space_time(env, source, key)
    check_random_draw(env, source, key)


def check_env_config(config: ExperimentConfig, source: str = "config") -> None:
    """Build the environment once and close it (and an SB3 learner's model on it), so that a bad option, map,
    thread count, memory estimate or constructor value fails before any run folder exists."""
    check_threads(config, source)
    env = make_env(config, source)
    try:
        check_movers(env.unwrapped, source)
        check_map_bounds(env.unwrapped, source)
        if config.evaluation is not None:
            from harness.evaluation import check_evaluation  # imports SB3: only where there is one to check

            check_evaluation(config, env.observation_space.shape, source)
        check_memory(config, env.observation_space.shape, source)
        if ALGORITHMS[config.algo].sb3:
            from harness.algos.sb3 import check_build  # imports Stable-Baselines3 (and torch)

            check_build(config, env, source)
    finally:
        env.close()
