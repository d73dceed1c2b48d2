"""Pre-flight checks: what ``harness check``, ``harness train`` and a sweep refuse before anything is written.

The machine (torch threads, memory for a replay buffer) and the learner (an SB3 class's constructor on the
configured environment) are checked here, by the learner's entry in `harness.config.learner_table.ALGORITHMS`, so that
`harness.core.environment` only builds environments and knows nothing of the algorithms. Stable-Baselines3 (and torch)
are imported only to check a config that names an SB3 learner or an evaluation: a sweep of the paper's DQN
checks its cells without them.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym

from envs.coverage import CoverageEnv
from harness.config import limits, sections
from harness.config.errors import ConfigError
from harness.config.learner_table import ALGORITHMS
from harness.config.schema import ExperimentConfig
from harness.core.environment import make_env
from harness.run.map_checks import check_map_bounds, check_movers, short_list


def check_threads(config: ExperimentConfig, source: str) -> None:
    """Refuse more torch threads than this process has CPU cores: they only slow torch down, and 10**5 of them
    crash it. A check of the machine, not of the config, so that a run folder made on a larger machine still
    loads (``harness report``) on a smaller one."""
    cores = limits.cpu_cores()
    if config.torch_threads > cores:
        raise ConfigError(source, "torch_threads", f"is {config.torch_threads} but this machine has {cores} CPU "
                          "cores for this process.")



def check_device(config: ExperimentConfig, source: str) -> None:
    """Refuse ``device: cuda`` where torch sees no CUDA device, a check of the machine as `check_threads` is
    (torch is imported only then)."""
    if config.device != "cuda":
        return
    import torch

    if not torch.cuda.is_available():
        raise ConfigError(source, "device", f"is cuda but torch {torch.__version__} sees no CUDA device on this "
                          "machine; use device: cpu (or auto, which takes cuda only where there is one).")


def check_memory(config: ExperimentConfig, observation_shape: Sequence[int], source: str) -> None:
    """Refuse a run of a learner with a replay buffer (`harness.config.learner_table.Algorithm.replay_buffer`: the
    DQNs) whose buffer and networks (`limits.dqn_memory_bytes`) would take more than `limits.MEMORY_FRACTION` of this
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
                          f"{short_list(config.policy.net_arch)}, observation {tuple(observation_shape)}); at most "
                          f"{limits.MEMORY_FRACTION:.0%} of this machine's {limits.human_bytes(have)} is allowed.")


def check_actions(config: ExperimentConfig, env: gym.Env, source: str) -> None:
    """Refuse a learner that cannot act in the environment's action space (SAC on the grid's 4 moves, the paper's
    DQN on continuous actions), naming the learners that can."""
    continuous = isinstance(env.action_space, gym.spaces.Box)
    if isinstance(env.unwrapped, CoverageEnv) and not ALGORITHMS[config.algo].sb3:
        raise ConfigError(source, "algo", f"{config.algo}'s greedy evaluation lists the robot's cells, and a coverage "
                          "state also holds the covered cells; train the coverage task with an SB3 learner (ppo, "
                          "maskable_ppo, dqn_sb3, qrdqn, a2c).")
    if ALGORITHMS[config.algo].takes(continuous):
        return
    kind = "continuous (Box)" if continuous else "discrete"
    able = sorted(name for name, algorithm in ALGORITHMS.items() if algorithm.takes(continuous))
    raise ConfigError(source, "algo", f"{config.algo} cannot learn {config.env.id}'s {kind} actions; these can: "
                      f"{', '.join(able)}.")


def check_env_config(config: ExperimentConfig, source: str = "config") -> None:
    """Build the environment once and close it (and an SB3 learner's model on it), so that a bad option, map,
    thread count, memory estimate or constructor value fails before any run folder exists."""
    check_threads(config, source)
    check_device(config, source)
    env = make_env(config, source)
    try:
        check_movers(env.unwrapped, source)
        check_map_bounds(env.unwrapped, source)
        if config.evaluation is not None:
            from harness.run.evaluation import check_evaluation  # imports SB3: only where there is one to check

            check_evaluation(config, env.observation_space.shape, source)
        check_actions(config, env, source)
        check_memory(config, env.observation_space.shape, source)
        if ALGORITHMS[config.algo].sb3:
            from harness.learners.sb3 import check_build  # imports Stable-Baselines3 (and torch)

            check_build(config, env, source)
    finally:
        env.close()
