"""gridnav-harness: experiment machinery for the paper's deep Q-learning path planner.

``harness.train(config) -> RunResult`` runs one experiment; ``harness.load_config`` reads and validates one;
``harness.load_run(run_dir)`` gives a finished run's trained model and its environment.
"""

from importlib.metadata import PackageNotFoundError, version

from harness.config import ExperimentConfig, load_config
from harness.errors import ConfigError
from harness.play import LoadedRun, load_run
from harness.train import RunResult, train

try:
    __version__ = version("gridnav-harness")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"

__all__ = ["ConfigError", "ExperimentConfig", "LoadedRun", "RunResult", "load_config", "load_run", "train"]
