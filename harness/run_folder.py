"""A run folder (``runs/<name>/seed-<N>/``): its file names and the one reader of its files.

`harness.train` writes a run folder; ``harness play``, ``harness report``, `harness.load_run`, the sweep folder's
reader and train's own resume check read it through the functions here, so that each file is parsed in one
place and a config read back is validated as every other config is (`harness.config.load_config`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd

from harness.config import ExperimentConfig, load_config
from harness.errors import ConfigError

CONFIG = "config.yaml"  #: the resolved config that ran (`ExperimentConfig.to_yaml`)
EPISODES = "episodes.csv"  #: one row per training episode (`harness.recorder.EPISODE_COLUMNS`)
SUMMARY = "summary.json"  #: the run's summary (`harness.recorder.run_summary`)
MODEL = "model.zip"  #: an SB3 model (the paper's DQN and the SB3 learners)
QTABLE = "qtable.npy"  #: tabular Q-learning's table, shape (states, 4)
TB = "tb"  #: TensorBoard event files
CHECKPOINT = "checkpoint.pt"  #: a run in training, to continue from (`harness.checkpoint`); removed when it ends

#: Everything a run writes.
RUN_FILES = (CONFIG, EPISODES, SUMMARY, MODEL, QTABLE, TB, CHECKPOINT)
#: Files made from a run's files (``harness report``, ``harness play --gif``) and a writer's temporary files.
DERIVED_FILES = ("report.md", "steps_per_episode.png", "greedy_paths.png", "greedy_path.gif", f"{CONFIG}.tmp",
                 f"{EPISODES}.tmp", f"{SUMMARY}.tmp", f"{CHECKPOINT}.tmp")


def read_config(run_dir: Path) -> ExperimentConfig:
    """The validated config of a run folder; `ConfigError` naming the folder when it holds none, or naming
    ``config.yaml`` and the key when the file is not a valid config."""
    if not (run_dir / CONFIG).exists():
        raise ConfigError(str(run_dir), "", f"not a run folder (no {CONFIG}).")
    return load_config(run_dir / CONFIG)


def is_complete(run_dir: Path) -> bool:
    """Whether the run finished writing its folder: ``summary.json`` is written last, atomically."""
    return (run_dir / SUMMARY).is_file()


def read_summary(run_dir: Path) -> dict[str, Any]:
    """A run folder's ``summary.json``; `ConfigError` naming the file when it is not a JSON object."""
    path = run_dir / SUMMARY
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(str(path), "", "is not UTF-8 text: not a summary the harness wrote.") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(str(path), "", f"is damaged: not valid JSON at line {exc.lineno} ({exc.msg}).") from None
    if not isinstance(summary, dict):
        raise ConfigError(str(path), "", "is damaged: not a JSON object.")
    return summary


def read_episodes(run_dir: Path) -> pd.DataFrame:
    """A run folder's ``episodes.csv``, one row per training episode."""
    return pd.read_csv(run_dir / EPISODES)
