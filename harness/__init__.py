"""gridnav-harness: experiment machinery for the paper's deep Q-learning path planner.

``harness.train(config) -> RunResult`` runs one experiment; ``harness.load_config`` reads and validates one.
"""

from harness.config import ExperimentConfig, load_config
from harness.errors import ConfigError
from harness.train import RunResult, train

__all__ = ["ConfigError", "ExperimentConfig", "RunResult", "load_config", "train"]
