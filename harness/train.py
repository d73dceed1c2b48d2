"""One training run from a config: the Python API behind ``harness train``."""

from __future__ import annotations

import random
import shutil
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import pandas as pd
import torch

from envs.planning import optimum
from harness.algos import RUNNERS
from harness.config import ExperimentConfig, apply_overrides, flat_config, load_config, validate
from harness.environment import check_env_config, make_env
from harness.greedy import GreedyEvaluator
from harness.progress import progress_bar
from harness.recorder import EpisodeRecorder, EpisodeWriter, Learner
from harness.writers import EpisodesCsv, LogLines, ProgressBar, SummaryJson, TensorBoardEvents

#: Files a run folder holds; an earlier run's copies are removed before a new run writes them.
RUN_FILES = ("config.yaml", "episodes.csv", "summary.json", "model.zip", "qtable.npy", "tb")


@dataclass(frozen=True)
class RunResult:
    """A finished run: its folder, its ``summary.json`` content, and its ``episodes.csv`` rows as a DataFrame
    (built from the recorded rows, as the file holds them)."""

    run_dir: Path
    summary: dict[str, Any]
    episodes: pd.DataFrame


def default_run_dir(config: ExperimentConfig) -> Path:
    """``runs/<name>/seed-<N>/``."""
    return Path("runs") / config.name / f"seed-{config.seed}"


def seed_everything(seed: int) -> None:
    """Seed Python's ``random``, NumPy's global generator and torch."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def resolve(config: ExperimentConfig | str | Path, seed: int | None = None,
            overrides: dict[str, Any] | None = None) -> tuple[ExperimentConfig, str]:
    """The effective config and the name of its source; ``seed`` (if given) wins over the config's."""
    if isinstance(config, ExperimentConfig):
        source = "config"
        data = config.model_dump()
        if overrides:
            config = validate(apply_overrides(data, overrides), source)
    else:
        source = str(config)
        config = load_config(config, overrides)
    if seed is not None:
        # model_copy(update=...) would skip validation, letting a negative --seed reach the seeding calls.
        config = validate({**config.model_dump(), "seed": seed}, "--seed")
    check_env_config(config, source)
    return config, source


def _prepare_run_dir(run_dir: Path) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        target = run_dir / name
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()


def run_hparams(config: ExperimentConfig, keys: Sequence[str] | None = None) -> dict[str, Any]:
    """The hyper-parameters a run shows in TensorBoard's HPARAMS tab, by dotted config key (`flat_config`).

    ``keys`` None (a single run): every key of the config, less the other algorithm's section (``qlearning.*``
    for DQN; ``dqn.*`` and ``policy.*`` for Q-learning). Given (a sweep, `Sweep.hparam_keys`): those keys and
    ``seed``, so that every run of a sweep has the same columns there.
    """
    flat = flat_config(config)
    if keys is None:
        unused = ("qlearning.",) if config.algo == "dqn" else ("dqn.", "policy.")
        return {k: v for k, v in flat.items() if not k.startswith(unused)}
    return {k: flat[k] for k in ("seed", *keys) if k in flat}


def train(config: ExperimentConfig | str | Path, *, seed: int | None = None, out: str | Path | None = None,
          overrides: dict[str, Any] | None = None, progress: bool | None = None,
          on_episode: Callable[[dict[str, Any]], None] | None = None, log_every: int | None = None,
          log_stream: TextIO | None = None, hparam_keys: Sequence[str] | None = None,
          tb_dir: str | Path | None = None) -> RunResult:
    """Train one run and write its folder (see the README, "What a run writes").

    Args:
        config: a config object or the path of a YAML config.
        seed: overrides ``config.seed``.
        out: the run folder (default ``runs/<name>/seed-<N>/``).
        overrides: dotted-key overrides, as ``--set`` gives them.
        progress: show a progress bar (default: when stderr is a terminal and ``CI`` is unset).
        on_episode: called with each ``episodes.csv`` row as training goes (see `EpisodeRecorder`).
        log_every: print a line every this many episodes to ``log_stream`` (default stdout); None: no lines.
        hparam_keys: the dotted config keys TensorBoard's HPARAMS tab shows (see `run_hparams`).
        tb_dir: the folder of the TensorBoard event file (default ``<run folder>/tb``; a sweep names it by cell).

    Raises:
        ConfigError: for a bad config, before anything is written.
    """
    config, _ = resolve(config, seed, overrides)
    run_dir = Path(out) if out is not None else default_run_dir(config)
    _prepare_run_dir(run_dir)
    tb_path = Path(tb_dir) if tb_dir is not None else run_dir / "tb"
    shutil.rmtree(tb_path, ignore_errors=True)  # a rerun's events replace the earlier run's
    (run_dir / "config.yaml").write_text(config.to_yaml(), encoding="utf-8")
    torch.set_num_threads(config.torch_threads)
    seed_everything(config.seed)
    env = make_env(config)
    evaluator = GreedyEvaluator(env.unwrapped)
    writers: list[EpisodeWriter] = [EpisodesCsv(run_dir / "episodes.csv"), SummaryJson(run_dir / "summary.json"),
                                    TensorBoardEvents(tb_path, run_hparams(config, hparam_keys))]
    bar = progress_bar(progress, total=config.budget.episodes, desc=f"{config.name} seed {config.seed}", unit="ep",
                       leave=False)
    if bar is not None:
        writers.append(ProgressBar(bar))
    if log_every is not None:
        writers.append(LogLines(config.name, config.seed, log_every, log_stream or sys.stdout,
                                config.budget.episodes))
    recorders: list[EpisodeRecorder] = []

    def record(learner: Learner) -> EpisodeRecorder:
        recorders.append(EpisodeRecorder(config, evaluator, learner, writers, on_episode=on_episode,
                                         mask_blocked=config.aids.action_masking))
        return recorders[-1]

    try:
        params = RUNNERS[config.algo](config, env, evaluator, record, run_dir)
    finally:
        env.close()
        if bar is not None:
            bar.close()
    (recorder,) = recorders
    summary = recorder.summary(optimum(env.unwrapped.grid), params)
    recorder.close(summary)
    return RunResult(run_dir, summary, recorder.frame())
