"""gridnav-harness: experiment machinery for the paper's deep Q-learning path planner.

``harness.train(config) -> RunResult`` runs one experiment; ``harness.load_config`` reads and validates one;
``harness.load_run(run_dir)`` gives a finished run's trained model and its environment.

The names are imported on first use (PEP 562 ``__getattr__``): importing a submodule, as every command does,
does not import torch and Stable-Baselines3 unless that command trains or loads a model.
"""

from __future__ import annotations

import importlib
import sys
import types
from importlib.metadata import PackageNotFoundError, version
from typing import Any

try:
    __version__ = version("gridnav-harness")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"

#: Each public name and the submodule that defines it.
_WHERE = {"ConfigError": "harness.errors", "ExperimentConfig": "harness.config", "load_config": "harness.config",
          "LoadedRun": "harness.play", "load_run": "harness.play", "RunResult": "harness.train",
          "train": "harness.train"}

__all__ = ["ConfigError", "ExperimentConfig", "LoadedRun", "RunResult", "load_config", "load_run", "train"]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'harness' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


class _Package(types.ModuleType):
    """The package's module type: importing the submodule ``harness.train`` binds it on the package after the
    fact, which would hide the function ``harness.train``; the function keeps the name, as it did when this
    file imported it eagerly (the submodule stays in ``sys.modules``)."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _WHERE and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
