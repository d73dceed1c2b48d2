"""One run's folder through its life, written alike by both engines (`harness.run.train.train` and the batched
engine's `harness.engines.run_state.open_run`): `RunFolder` refuses a folder that holds anything but a run of
this config and seed, prepares it (an earlier run's files removed, ``config.yaml`` written first), and builds the
run's writers (``episodes.csv``, ``summary.json``, TensorBoard events); the summary is the recorder's, written
last, so a folder with ``summary.json`` is a finished run."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym

from harness.config.errors import ConfigError
from harness.config.learner_table import ALGORITHMS
from harness.config.loader import flat_config
from harness.config.schema import ExperimentConfig
from harness.core.files import atomic_write
from harness.core.recorder import EpisodeWriter
from harness.run.run_folder import (
    CHECKPOINT,
    CONFIG,
    DERIVED_FILES,
    EPISODES,
    LOCK,
    RUN_FILES,
    SUMMARY,
    TB,
    RunFolderLock,
    is_complete,
    read_config,
)
from harness.run.writers import EpisodesCsv, SummaryJson, TensorBoardEvents


class RunFolderRefusedError(ConfigError):
    """A run folder that holds something other than a run of this config and seed: ``reason`` says what."""

    def __init__(self, source: str, run_dir: Path, reason: str, hint: str) -> None:
        super().__init__(source, str(run_dir), reason + hint)
        self.run_dir, self.reason = run_dir, reason


def foreign_content(run_dir: Path, config: ExperimentConfig) -> str | None:
    """Why ``run_dir`` is not a folder that ``config`` (with its seed) may write into, or None when it is: a
    missing or empty folder, or one holding only the files of a run of this same config and seed."""
    if not run_dir.exists():
        return None
    if not run_dir.is_dir():
        return "is not a folder."
    names = {p.name for p in run_dir.iterdir()} - {LOCK}  # a lock (or a killed run's file) is no content
    if not names:
        return None
    unknown = sorted(names - set(RUN_FILES) - set(DERIVED_FILES))
    if unknown:
        return f"holds {len(unknown)} file(s) that no run writes (such as {unknown[0]!r})."
    try:
        saved = read_config(run_dir)
    except (OSError, UnicodeDecodeError, ValueError):  # ConfigError and YAMLError are ValueErrors
        # A run that stopped before its config was whole (a full disk, a kill) left only run files and no
        # summary: its folder is re-run, as a sweep's resume needs. A finished run's damaged config is not.
        return None if not is_complete(run_dir) else f"holds run files without a valid {CONFIG}."
    if saved == config:
        return None
    if saved.model_copy(update={"seed": config.seed}) == config:
        return f"holds the run of seed {saved.seed}, not of seed {config.seed}."
    return "holds the run of a different config (its config.yaml differs)."


def run_hparams(config: ExperimentConfig, keys: Sequence[str] | None = None) -> dict[str, Any]:
    """The hyper-parameters a run shows in TensorBoard's HPARAMS tab, by dotted config key (`flat_config`).

    ``keys`` None (a single run): every key of the config, less the other algorithms' sections (and
    ``policy.*`` for Q-learning). Given (a sweep, `Sweep.hparam_keys`): those keys and ``seed``, so that every
    run of a sweep has the same columns there.
    """
    flat = flat_config(config)
    if keys is None:
        others = [name for name in ALGORITHMS if name != config.algo]
        others += ["policy"] if config.algo == "qlearning" else []
        return {k: v for k, v in flat.items() if k.split(".")[0] not in others}
    return {k: flat[k] for k in ("seed", *keys) if k in flat}


class RunFolder:
    """The folder of one run of ``config``: ``path``, its TensorBoard folder ``tb_path`` (``path/tb`` unless a
    sweep names it by cell), and the steps every engine takes in it, in this order: `refuse_foreign` (before
    anything is written), `lock` (held for the run's life), `prepare`, then `writers`."""

    def __init__(self, path: Path, config: ExperimentConfig, tb_dir: Path | None = None) -> None:
        self.path, self.config = path, config
        self.tb_path = tb_dir if tb_dir is not None else path / TB

    def refuse_foreign(self, source: str = "--out", overwrite: bool = False) -> str | None:
        """Refuse a folder that holds anything but a run of this config and seed (unless ``overwrite``); what
        it holds else (`foreign_content`), which ``overwrite`` lets the run replace."""
        problem = foreign_content(self.path, self.config)
        if problem is not None and not (overwrite and self.path.is_dir()):
            hint = " Pass --overwrite to replace its run files." if self.path.is_dir() else ""
            raise RunFolderRefusedError(source, self.path, problem, hint)
        return problem

    def lock(self) -> RunFolderLock:
        """The folder's lock (`RunFolderLock`), not yet taken: ``with folder.lock():`` or ``.acquire()``."""
        return RunFolderLock(self.path)

    def prepare(self, *, continuing: bool = False) -> None:
        """Create the folder, remove an earlier run's files (never files that no run writes; a run that
        ``continuing`` from its checkpoint keeps the checkpoint and its TensorBoard events), then write
        ``config.yaml``, the effective config, before any other file."""
        self.path.mkdir(parents=True, exist_ok=True)
        keep = (CHECKPOINT, TB) if continuing else ()
        for name in (*RUN_FILES, *DERIVED_FILES):
            target = self.path / name
            if name in keep:
                continue
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            elif target.exists() or target.is_symlink():
                target.unlink()
        if not continuing:
            shutil.rmtree(self.tb_path, ignore_errors=True)  # a rerun's events replace the earlier run's
        atomic_write(self.path / CONFIG, self.config.to_yaml())

    def writers(self, env: gym.Env, hparam_keys: Sequence[str] | None = None) -> list[EpisodeWriter]:
        """The run's file writers: ``episodes.csv``, ``summary.json`` and the TensorBoard events (with the
        HPARAMS of `run_hparams`)."""
        return [EpisodesCsv(self.path / EPISODES), SummaryJson(self.path / SUMMARY),
                TensorBoardEvents(self.tb_path, run_hparams(self.config, hparam_keys),
                                  time_limit=env.spec.max_episode_steps if env.spec is not None else None,
                                  collision_ends=env.unwrapped.on_collision == "terminate",
                                  greedy_eval=self.config.eval_callback is None)]
