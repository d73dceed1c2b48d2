"""Training algorithms, by the name a config's ``algo`` key gives.

Each is ``run(config, env, evaluator, record, run_dir) -> parameter count``: it builds its learner, gets its
recorder from ``record(learner)`` (`harness.recorder.Learner`: the greedy action of every state of
``evaluator``, epsilon, training scalars), trains until the recorder says stop, and saves its model into ``run_dir``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

from harness.algos import dqn, qlearning, sb3
from harness.config import ExperimentConfig
from harness.greedy import GreedyEvaluator
from harness.recorder import EpisodeRecorder, Learner
from harness.sections import SB3_ALGORITHMS

#: Builds the run's recorder around the algorithm's learner.
RecorderFactory = Callable[[Learner], EpisodeRecorder]
Runner = Callable[[ExperimentConfig, gym.Env, GreedyEvaluator, RecorderFactory, Path], int]

RUNNERS: dict[str, Runner] = {"dqn": dqn.run, "qlearning": qlearning.run, **{name: sb3.run for name in SB3_ALGORITHMS}}
