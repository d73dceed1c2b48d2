"""One training run from a config: the Python API behind ``harness train``."""

from __future__ import annotations

import random
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from envs.planning import optimum
from harness.algos import RUNNERS
from harness.config import ExperimentConfig, apply_overrides, load_config, validate, validate_overridden
from harness.environment import check_env_config, make_env
from harness.greedy import GreedyEvaluator
from harness.progress import progress_bar
from harness.recorder import EpisodeRecorder

#: Files a run folder holds; an earlier run's copies are removed before a new run writes them.
RUN_FILES = ("config.yaml", "episodes.csv", "summary.json", "model.zip", "qtable.npy", "tb")


@dataclass(frozen=True)
class RunResult:
    """A finished run: its folder, its ``summary.json`` content, and its ``episodes.csv`` as a DataFrame."""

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
            config = validate_overridden(apply_overrides(data, overrides), list(overrides), source)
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


def train(config: ExperimentConfig | str | Path, *, seed: int | None = None, out: str | Path | None = None,
          overrides: dict[str, Any] | None = None, progress: bool | None = None,
          on_episode: Callable[[dict[str, Any]], None] | None = None) -> RunResult:
    """Train one run and write its folder (see the README, "What a run writes").

    Args:
        config: a config object or the path of a YAML config.
        seed: overrides ``config.seed``.
        out: the run folder (default ``runs/<name>/seed-<N>/``).
        overrides: dotted-key overrides, as ``--set`` gives them.
        progress: show a progress bar (default: when stderr is a terminal and ``CI`` is unset).
        on_episode: called with each ``episodes.csv`` row as training goes (see `EpisodeRecorder`).

    Raises:
        ConfigError: for a bad config, before anything is written.
    """
    config, _ = resolve(config, seed, overrides)
    run_dir = Path(out) if out is not None else default_run_dir(config)
    _prepare_run_dir(run_dir)
    (run_dir / "config.yaml").write_text(config.to_yaml(), encoding="utf-8")
    torch.set_num_threads(config.torch_threads)
    seed_everything(config.seed)
    env = make_env(config)
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(log_dir=str(run_dir / "tb"))
    bar = progress_bar(progress, total=config.budget.episodes, desc=f"{config.name} seed {config.seed}", unit="ep",
                       leave=False)
    recorder = EpisodeRecorder(config, GreedyEvaluator(env.unwrapped), writer=writer, progress=bar,
                               on_episode=on_episode,
                               mask_blocked=config.aids.action_masking)
    try:
        params = RUNNERS[config.algo](config, env, recorder, run_dir)
    finally:
        env.close()
        if bar is not None:
            bar.close()
    timesteps = int(recorder.rows[-1]["timesteps"]) if recorder.rows else 0
    summary = recorder.summary(optimum(env.unwrapped.grid), params, timesteps)
    recorder.write(run_dir, summary)
    recorder.flush_tensorboard()
    _write_hparams(writer, config, summary)
    writer.close()
    return RunResult(run_dir, summary, pd.read_csv(run_dir / "episodes.csv"))


def _write_hparams(writer: Any, config: ExperimentConfig, summary: dict[str, Any]) -> None:
    """Put the hyper-parameters and headline metrics in TensorBoard's HPARAMS tab, in the run's own event file."""
    from torch.utils.tensorboard.summary import hparams

    hp = {"algo": config.algo, "env": config.env.id, "seed": config.seed,
          "exploration.initial": config.exploration.initial, "exploration.decay": config.exploration.decay}
    if config.algo == "dqn":
        hp.update({f"dqn.{k}": v for k, v in config.dqn.model_dump().items()})
    else:
        hp.update({f"qlearning.{k}": v for k, v in config.qlearning.model_dump().items()})
    conv = summary["convergence_episode"]
    metrics = {"hparam/convergence_episode": float(conv) if conv else float("nan"),
               "hparam/final_greedy_success": float(summary["final_greedy"]["success"]),
               "hparam/max_steps": float(summary["max_steps"] or 0)}
    for event in hparams(hp, metrics):
        writer.file_writer.add_summary(event)
    for tag, value in metrics.items():
        writer.add_scalar(tag, value, summary["episodes"])
