"""Training algorithms, by the name a config's ``algo`` key gives.

Each is ``run(config, env, recorder, run_dir) -> parameter count``: it trains until the recorder says stop and
saves its model into ``run_dir``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym

from harness.algos import dqn, qlearning
from harness.config import ExperimentConfig
from harness.recorder import EpisodeRecorder

Runner = Callable[[ExperimentConfig, gym.Env, EpisodeRecorder, Path], int]

RUNNERS: dict[str, Runner] = {"dqn": dqn.run, "qlearning": qlearning.run}
