"""Training algorithms, by the name a config's ``algo`` key gives.

Each is ``run(config, env, evaluator, record, run_dir) -> parameter count``: it builds its learner, gets its
recorder from ``record(learner)`` (`harness.recorder.Learner`: Q-values of every state of ``evaluator``,
epsilon, training scalars), trains until the recorder says stop, and saves its model into ``run_dir``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

from harness.algos import dqn, qlearning
from harness.config import ExperimentConfig
from harness.greedy import GreedyEvaluator
from harness.recorder import EpisodeRecorder, Learner

#: Builds the run's recorder around the algorithm's learner.
RecorderFactory = Callable[[Learner], EpisodeRecorder]
Runner = Callable[[ExperimentConfig, gym.Env, GreedyEvaluator, RecorderFactory, Path], int]

RUNNERS: dict[str, Runner] = {"dqn": dqn.run, "qlearning": qlearning.run}
