"""The training function of every learner of the table (`harness.config.learner_table.ALGORITHMS`), by its ``algo``
name.

Each is ``run(config, env, evaluator, record, run_dir) -> parameter count``: it builds its learner, gets its
recorder from ``record(learner)`` (`harness.core.recorder.Learner`: the greedy action of every state of
``evaluator``, epsilon, training scalars), trains until the recorder says stop, and saves its model into ``run_dir``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

from harness.config.learner_table import ALGORITHMS, RunnerKind
from harness.config.schema import ExperimentConfig
from harness.core.greedy import GreedyEvaluator
from harness.core.recorder import EpisodeRecorder, Learner
from harness.learners import dqn, qlearning, sb3

#: Builds the run's recorder around the algorithm's learner.
RecorderFactory = Callable[[Learner], EpisodeRecorder]
Runner = Callable[[ExperimentConfig, gym.Env, GreedyEvaluator, RecorderFactory, Path], int]

#: The training function of each kind of runner (`harness.config.learner_table.Algorithm.runner`).
RUNNER_KINDS: dict[RunnerKind, Runner] = {"dqn": dqn.run, "qlearning": qlearning.run, "sb3": sb3.run}
RUNNERS: dict[str, Runner] = {name: RUNNER_KINDS[algorithm.runner] for name, algorithm in ALGORITHMS.items()}
