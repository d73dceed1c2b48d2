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
from harness.config import ExperimentConfig, apply_overrides, load_config, load_yaml_text, validate, validate_overridden
from harness.environment import check_env_config, make_env
from harness.errors import ConfigError
from harness.greedy import GreedyEvaluator
from harness.interrupt import stop_on_sigint, stop_requested
from harness.progress import progress_bar
from harness.recorder import EpisodeRecorder

#: Files a run folder holds; an earlier run's copies are removed before a new run writes them.
RUN_FILES = ("config.yaml", "episodes.csv", "summary.json", "model.zip", "qtable.npy", "tb")
#: Files ``harness report RUN_DIR`` adds to a run folder, and the temporary files of its atomic writes.
DERIVED_FILES = ("report.md", "steps_per_episode.png", "greedy_paths.png", "episodes.csv.tmp", "summary.json.tmp")


@dataclass(frozen=True)
class RunResult:
    """A finished run: its folder, its ``summary.json`` content, and its ``episodes.csv`` as a DataFrame."""

    run_dir: Path
    summary: dict[str, Any]
    episodes: pd.DataFrame


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT stopped the run at the end of a step; its folder was written (``summary.json`` has
    ``"interrupted": true``) and ``result`` is its `RunResult`. A KeyboardInterrupt, so that code which does not
    know it still stops."""

    def __init__(self, result: RunResult) -> None:
        super().__init__(f"{result.run_dir}: interrupted after {result.summary['episodes']} episodes")
        self.result = result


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


def foreign_content(run_dir: Path, config: ExperimentConfig) -> str | None:
    """Why ``run_dir`` is not a folder that ``config`` (with its seed) may write into, or None when it is: a
    missing or empty folder, or one holding only the files of a run of this same config and seed."""
    if not run_dir.exists():
        return None
    if not run_dir.is_dir():
        return "is not a folder."
    names = {p.name for p in run_dir.iterdir()}
    if not names:
        return None
    unknown = sorted(names - set(RUN_FILES) - set(DERIVED_FILES))
    if unknown:
        return f"holds {len(unknown)} file(s) that no run writes (such as {unknown[0]!r})."
    try:
        saved = validate(load_yaml_text((run_dir / "config.yaml").read_text(encoding="utf-8")), "config.yaml")
    except (OSError, UnicodeDecodeError, ValueError):  # ConfigError and YAMLError are ValueErrors
        return "holds run files without a valid config.yaml."
    if saved == config:
        return None
    if saved.model_copy(update={"seed": config.seed}) == config:
        return f"holds the run of seed {saved.seed}, not of seed {config.seed}."
    return "holds the run of a different config (its config.yaml differs)."


def _prepare_run_dir(run_dir: Path, config: ExperimentConfig, overwrite: bool, source: str) -> None:
    """Create ``run_dir``, refusing one that holds anything but a run of this config and seed unless
    ``overwrite``; remove an earlier run's files (never files that no run writes)."""
    problem = foreign_content(run_dir, config)
    if problem is not None and not (overwrite and run_dir.is_dir()):
        hint = " Pass --overwrite to replace its run files." if run_dir.is_dir() else ""
        raise ConfigError(source, str(run_dir), problem + hint)
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in (*RUN_FILES, *DERIVED_FILES):
        target = run_dir / name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        elif target.exists() or target.is_symlink():
            target.unlink()


def train(config: ExperimentConfig | str | Path, *, seed: int | None = None, out: str | Path | None = None,
          overrides: dict[str, Any] | None = None, progress: bool | None = None,
          on_episode: Callable[[dict[str, Any]], None] | None = None, overwrite: bool = False) -> RunResult:
    """Train one run and write its folder (see the README, "What a run writes").

    Args:
        config: a config object or the path of a YAML config.
        seed: overrides ``config.seed``.
        out: the run folder (default ``runs/<name>/seed-<N>/``).
        overrides: dotted-key overrides, as ``--set`` gives them.
        progress: show a progress bar (default: when stderr is a terminal and ``CI`` is unset).
        on_episode: called with each ``episodes.csv`` row as training goes (see `EpisodeRecorder`).
        overwrite: write into a folder that holds something other than a run of this config and seed
            (its run files are replaced; files no run writes are left alone).

    Raises:
        ConfigError: for a bad config or a foreign run folder, before anything is written.
        TrainingInterrupted: after SIGINT stopped the run and its folder was written.
    """
    config, _ = resolve(config, seed, overrides)
    run_dir = Path(out) if out is not None else default_run_dir(config)
    _prepare_run_dir(run_dir, config, overwrite, "--out" if out is not None else "run folder")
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
    with stop_on_sigint():
        try:
            params = RUNNERS[config.algo](config, env, recorder, run_dir)
        finally:
            env.close()
            if bar is not None:
                bar.close()
        interrupted = stop_requested()
        timesteps = int(recorder.rows[-1]["timesteps"]) if recorder.rows else 0
        summary = {**recorder.summary(optimum(env.unwrapped.grid), params, timesteps), "interrupted": interrupted}
        recorder.write(run_dir, summary)
        recorder.flush_tensorboard()
        _write_hparams(writer, config, summary)
        writer.close()
    result = RunResult(run_dir, summary, pd.read_csv(run_dir / "episodes.csv"))
    if interrupted:
        raise TrainingInterrupted(result)
    return result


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
