"""gridnav-harness: experiment machinery for the paper's deep Q-learning path planner.

``harness.train(config) -> RunResult`` runs one experiment; ``harness.load_config`` reads and validates one;
``harness.load_run(run_dir)`` gives a finished run's trained model and its environment.

The names are imported on first use (PEP 562 ``__getattr__``): importing a submodule, as every command does,
does not import torch and Stable-Baselines3 unless that command trains or loads a model. No submodule shares a
name with them (training is `harness.run.train`), so ``harness.train`` is always the function.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import Any

try:
    __version__ = version("gridnav-harness")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"

#: Each public name and the module that defines it.
_WHERE = {"ConfigError": "harness.config.errors", "ExperimentConfig": "harness.config.schema",
          "load_config": "harness.config.loader", "LoadedRun": "harness.run.play", "load_run": "harness.run.play",
          "RunResult": "harness.run.train", "train": "harness.run.train"}

__all__ = ["ConfigError", "ExperimentConfig", "LoadedRun", "RunResult", "load_config", "load_run", "train"]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'harness' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value
