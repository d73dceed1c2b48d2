"""The learners a config's ``algo`` key may name: one table (`ALGORITHMS`) that the config, the SB3 sections,
the pre-flight checks and the runners all read, so that a learner is added in one place.

This module holds data only and imports nothing heavy: `harness.config.schema` reads it to build its sections, and
reading a config must not import Stable-Baselines3's classes or sb3-contrib (`harness.config.sections` imports a class
only when a section is checked). The training functions that the table's ``runner`` names are dispatched by
`harness.learners`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

#: Training functions: ``dqn`` the paper's DQN (`harness.learners.dqn`), ``qlearning`` tabular Q-learning (Eq. 1,
#: `harness.learners.qlearning`), ``sb3`` a Stable-Baselines3 / sb3-contrib class trained as its library trains it
#: (`harness.learners.sb3`).
RunnerKind = Literal["dqn", "qlearning", "sb3"]
#: The action spaces a learner takes: ``discrete`` (the grid's 4 moves), ``box`` (continuous actions, the
#: GridNav-Continuous-* worlds) or ``both``.
ActionKind = Literal["discrete", "box", "both"]


@dataclass(frozen=True)
class Algorithm:
    """One learner of the table.

    Attributes:
        name: the config's ``algo`` value, and the name of its config section (``dqn:``, ``ppo:`` ...).
        runner: the training function that runs it (`RunnerKind`).
        library: for an ``sb3`` runner, the package whose public API holds the class (``stable_baselines3`` or
            ``sb3_contrib``), imported only when the class is needed; None for the harness's own learners.
        class_name: the class in ``library`` (``PPO``); its constructor's keywords are the section's keys.
        value_based: acts greedily on values and explores by epsilon (Q-learning, the DQNs); an SB3 one by its
            own section's ``exploration_*`` keys. The others are policy-gradient or evolution-strategy learners.
        replay_buffer: keeps a replay buffer (``buffer_size`` transitions) beside its network, which the
            pre-flight memory check bounds; a Q-table (4 values per state) and on-policy rollouts are small.
        on_policy: an on-policy learner whose defaults assume several environments stepping at once
            (``env.n_envs``).
        masked: takes the environment's ``action_masks()`` in its greedy choice by itself (MaskablePPO).
        resumable: its training loop has a point between updates where a checkpoint is taken
            (``checkpoint_every``, `harness.core.checkpoint`); ARS evaluates a population inside one update.
        actions: the action spaces it takes (`ActionKind`), checked against the environment's before a run.
    """

    name: str
    runner: RunnerKind
    library: Literal["stable_baselines3", "sb3_contrib"] | None = None
    class_name: str | None = None
    value_based: bool = False
    replay_buffer: bool = False
    on_policy: bool = False
    masked: bool = False
    resumable: bool = True
    actions: ActionKind = "discrete"

    def takes(self, continuous: bool) -> bool:
        """True when it learns on an environment with continuous (``Box``) or discrete actions."""
        return self.actions == "both" or self.actions == ("box" if continuous else "discrete")

    def __post_init__(self) -> None:
        if self.sb3 != (self.library is not None and self.class_name is not None):
            raise ValueError(f"{self.name}: an sb3 runner needs a library and a class name, and only it has them")

    @property
    def sb3(self) -> bool:
        """True for a Stable-Baselines3 or sb3-contrib learner, whose section is that class's keywords."""
        return self.runner == "sb3"


_TABLE = (
    Algorithm("dqn", "dqn", value_based=True, replay_buffer=True),  # the paper's
    Algorithm("qlearning", "qlearning", value_based=True),
    # The zoo's names, with dqn_sb3 for plain SB3 DQN (dqn is the paper's).
    Algorithm("ppo", "sb3", "stable_baselines3", "PPO", on_policy=True, actions="both"),
    Algorithm("a2c", "sb3", "stable_baselines3", "A2C", on_policy=True, actions="both"),
    Algorithm("dqn_sb3", "sb3", "stable_baselines3", "DQN", value_based=True, replay_buffer=True),
    Algorithm("qrdqn", "sb3", "sb3_contrib", "QRDQN", value_based=True, replay_buffer=True),
    Algorithm("maskable_ppo", "sb3", "sb3_contrib", "MaskablePPO", on_policy=True, masked=True),
    Algorithm("trpo", "sb3", "sb3_contrib", "TRPO", on_policy=True, actions="both"),
    Algorithm("ars", "sb3", "sb3_contrib", "ARS", resumable=False, actions="both"),
    # Continuous actions only (``Box``; the GridNav-Continuous-* worlds); ppo and a2c above take both.
    Algorithm("sac", "sb3", "stable_baselines3", "SAC", replay_buffer=True, actions="box"),
    Algorithm("td3", "sb3", "stable_baselines3", "TD3", replay_buffer=True, actions="box"),
    Algorithm("ddpg", "sb3", "stable_baselines3", "DDPG", replay_buffer=True, actions="box"),
    Algorithm("tqc", "sb3", "sb3_contrib", "TQC", replay_buffer=True, actions="box"),
    Algorithm("crossq", "sb3", "sb3_contrib", "CrossQ", replay_buffer=True, actions="box"),
)

#: ``algo`` name -> its learner, in the order a config lists their sections.
ALGORITHMS: dict[str, Algorithm] = {algorithm.name: algorithm for algorithm in _TABLE}
#: The Stable-Baselines3 and sb3-contrib learners, whose config sections hold their class's own keywords.
SB3_ALGORITHMS: tuple[str, ...] = tuple(name for name, algorithm in ALGORITHMS.items() if algorithm.sb3)
