"""One training run from a config: the Python API behind ``harness train``."""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import pandas as pd
import torch
from stable_baselines3.common.utils import set_random_seed

from envs.planning import env_optimum
from harness.config.errors import ConfigError
from harness.config.loader import apply_overrides, load_config, validate_overridden
from harness.config.schema import ExperimentConfig
from harness.core.checkpoint import (
    FIX,
    Checkpoint,
    CheckpointMismatchError,
    capture_rng,
    read_checkpoint,
    write_checkpoint,
)
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.interrupt import stop_on_sigint, stop_requested
from harness.core.policy_rollout import greedy_evaluator
from harness.core.progress import progress_bar
from harness.core.recorder import EpisodeRecorder, EpisodeWriter, Learner
from harness.learners import RUNNERS
from harness.run.evaluation import evaluate_run
from harness.run.lifecycle import RunFolder
from harness.run.preflight import check_env_config
from harness.run.run_folder import (
    CHECKPOINT,
    CONFIG,
    MODEL,
    QTABLE,
    read_config,
)
from harness.run.writers import LogLines, ProgressBar


@dataclass(frozen=True)
class RunResult:
    """A finished run: its folder, its ``summary.json`` content, and its ``episodes.csv`` rows as a DataFrame
    (built from the recorded rows, as the file holds them)."""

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


def resolve(config: ExperimentConfig | Mapping[str, Any] | str | Path, seed: int | None = None,
            overrides: dict[str, Any] | None = None, *, checked: bool = False) -> tuple[ExperimentConfig, str]:
    """The effective config and the name of its source; ``seed`` (if given) wins over the config's.

    ``config`` is a config object, a mapping of the YAML file's content (validated here; its source is
    ``config``) or the path of a YAML file. A config object was validated when it was made: with no
    ``overrides`` it is not validated again, and a seed is set on it by `ExperimentConfig.with_seed`, which
    checks the seed alone. A pre-flight problem (`check_env_config`) at a key that an override sets, or lies
    under, names ``--set``, as a schema problem there does (`validate_overridden`). ``checked``: the config was
    pre-flight checked already (no overrides: `train`'s).
    """
    overrides = overrides or {}
    if isinstance(config, ExperimentConfig | Mapping):
        source = "config"
        data = config.model_dump() if isinstance(config, ExperimentConfig) else dict(config)
        if overrides or not isinstance(config, ExperimentConfig):
            config = validate_overridden(apply_overrides(data, overrides), list(overrides), source)
    else:
        source = str(config)
        config = load_config(config, overrides)
    if seed is not None:
        config = config.with_seed(seed)
    if checked and not overrides:
        return config, source
    try:
        check_env_config(config, source)
    except ConfigError as exc:
        if exc.key and any(exc.key == k or exc.key.startswith(f"{k}.") for k in overrides):
            raise ConfigError("--set", exc.key, exc.problem) from None
        raise
    return config, source


def _checkpoint_to_continue(folder: RunFolder, overwrite: bool, source: str,
                            trust: bool = False) -> Checkpoint | None:
    """The checkpoint a run continues from in ``folder`` (`harness.core.checkpoint`), or None: none there, or
    ``overwrite`` (a run from the start). Refuses, before anything is written, a folder that holds anything but
    a run of this config and seed (unless ``overwrite``) and a damaged checkpoint; one of an older harness (a
    pickle) is read only with ``trust``."""
    problem = folder.refuse_foreign(source, overwrite)
    if overwrite or problem is not None or not (folder.path / CHECKPOINT).is_file():
        return None
    return read_checkpoint(folder.path / CHECKPOINT, folder.config.to_yaml(), trust=trust)


def start_from_run(config: ExperimentConfig, source_dir: Path, run_dir: Path) -> Path:
    """The trained model file of ``source_dir`` that a run of ``config`` in ``run_dir`` starts from (``--from``);
    `ConfigError` naming ``--from`` when the folder is not a run with a model, is ``run_dir`` itself, or trained
    another learner, network or observation (the weights would not fit)."""
    if source_dir.resolve() == run_dir.resolve():
        raise ConfigError("--from", str(source_dir), "is the run folder this run writes; choose another --out.")
    source = read_config(source_dir)
    model = source_dir / (QTABLE if source.algo == "qlearning" else MODEL)
    if not model.is_file():
        raise ConfigError("--from", str(source_dir), f"holds no trained model ({model.name}).")
    if source.algo != "qlearning":  # SB3's set_parameters reads it: parameter files of tensors alone, no data
        from harness.run.play import check_parameters

        check_parameters(model)
    if source.algo != config.algo:
        raise ConfigError("--from", str(source_dir), f"trained {source.algo}, not {config.algo}: its weights do "
                          "not fit this learner.")
    if config.algo != "qlearning" and (source.policy.net_arch, source.policy.activation) != \
            (config.policy.net_arch, config.policy.activation):
        raise ConfigError("--from", str(source_dir), f"has the network {source.policy.net_arch} "
                          f"{source.policy.activation}, this config {config.policy.net_arch} "
                          f"{config.policy.activation}: its weights do not fit.")
    mine, theirs = make_env(config), make_env(source, str(source_dir / CONFIG))
    try:
        if mine.observation_space != theirs.observation_space:
            raise ConfigError("--from", str(source_dir), f"observed {theirs.observation_space}, this config "
                              f"observes {mine.observation_space}: its weights do not fit.")
        if config.algo == "qlearning" and GreedyEvaluator(mine.unwrapped).states != \
                GreedyEvaluator(theirs.unwrapped).states:
            raise ConfigError("--from", str(source_dir), "has a Q-table of another map's states.")
    finally:
        mine.close()
        theirs.close()
    return model


def train(config: ExperimentConfig | Mapping[str, Any] | str | Path, *, seed: int | None = None,
          out: str | Path | None = None, overrides: dict[str, Any] | None = None, progress: bool | None = None,
          on_episode: Callable[[dict[str, Any]], None] | None = None, log_every: int | None = None,
          log_stream: TextIO | None = None, hparam_keys: Sequence[str] | None = None,
          tb_dir: str | Path | None = None, overwrite: bool = False,
          start_from: str | Path | None = None, trust_run_folder: bool = False,
          checked: bool = False) -> RunResult:
    """Train one run and write its folder (see the README, "What a run writes").

    Args:
        config: a config object, a mapping of a YAML config's content, or the path of a YAML config.
        seed: overrides ``config.seed``.
        out: the run folder (default ``runs/<name>/seed-<N>/``).
        overrides: dotted-key overrides, as ``--set`` gives them.
        progress: show a progress bar (default: when stderr is a terminal and ``CI`` is unset).
        on_episode: called with each ``episodes.csv`` row as training goes (see `EpisodeRecorder`).
        log_every: print a line every this many episodes to ``log_stream`` (default stdout); None: no lines.
        hparam_keys: the dotted config keys TensorBoard's HPARAMS tab shows (see `harness.run.lifecycle.run_hparams`).
        tb_dir: the folder of the TensorBoard event file (default ``<run folder>/tb``; a sweep names it by cell).
        overwrite: write into a folder that holds something other than a run of this config and seed
            (its run files are replaced; files no run writes are left alone), or start again a run that holds
            a checkpoint.
        start_from: a run folder whose trained model (``model.zip``, ``qtable.npy``) the run starts from, as
            rl-zoo's ``--trained-agent`` (`start_from_run`); the new run counts its episodes and steps afresh.
        trust_run_folder: continue from a checkpoint that an older harness wrote as a pickle (unpickling it runs
            whatever code it holds: only for folders from a trusted source); a checkpoint of this harness never
            needs it.
        checked: ``config`` (a config object) was pre-flight checked already (`check_env_config`; a sweep checks
            each cell once), so it is not built once more here to check it.

    A folder holding a checkpoint of this config (``checkpoint_every``, ``checkpoint_every_timesteps``,
    `harness.core.checkpoint`) is continued from
    it: its episodes up to the checkpoint are kept, the rest run again, as a run that never stopped runs them.
    The run holds its folder's lock (`harness.run.run_folder.RunFolderLock`) from before it reads the folder to its
    end: a second ``train`` on the same folder meanwhile is refused.

    Raises:
        ConfigError: for a bad config, a foreign run folder or one in use, before anything is written.
        TrainingInterrupted: after SIGINT stopped the run and its folder was written.
    """
    config, _ = resolve(config, seed, overrides, checked=checked)
    run_dir = Path(out) if out is not None else default_run_dir(config)
    start = start_from_run(config, Path(start_from), run_dir) if start_from is not None else None
    source = "--out" if out is not None else "run folder"
    folder = RunFolder(run_dir, config, Path(tb_dir) if tb_dir is not None else None)
    folder.refuse_foreign(source, overwrite)  # before the lock creates the folder
    with folder.lock():
        return _train_in(config, folder, source, start=start, start_from=start_from, progress=progress,
                         on_episode=on_episode, log_every=log_every, log_stream=log_stream, hparam_keys=hparam_keys,
                         overwrite=overwrite, trust_run_folder=trust_run_folder)


def _train_in(config: ExperimentConfig, folder: RunFolder, source: str, *, start: Path | None,
              start_from: str | Path | None, progress: bool | None,
              on_episode: Callable[[dict[str, Any]], None] | None, log_every: int | None,
              log_stream: TextIO | None, hparam_keys: Sequence[str] | None,
              overwrite: bool, trust_run_folder: bool) -> RunResult:
    """`train` in ``folder``, whose lock the caller holds."""
    run_dir = folder.path
    resumed = _checkpoint_to_continue(folder, overwrite, source, trust_run_folder)
    folder.prepare(continuing=resumed is not None)
    if resumed is not None:
        print(f"{run_dir}: continuing from its checkpoint after episode {len(resumed.rows)} "
              f"({resumed.timesteps} timesteps)", file=sys.stderr)
    torch.set_num_threads(config.torch_threads)
    # Python's random, NumPy's global generator and torch (SB3's own seeding: the runs are CPU-only, so its
    # CUDA flags never apply); the environment and its action space take the seed from the learner.
    set_random_seed(config.seed)
    env = make_env(config)
    evaluator = greedy_evaluator(env)
    writers: list[EpisodeWriter] = folder.writers(env, hparam_keys)
    bar = progress_bar(progress, total=config.budget.episodes, desc=f"{config.name} seed {config.seed}", unit="ep",
                       leave=False)
    if bar is not None:
        writers.append(ProgressBar(bar))
    if log_every is not None:
        writers.append(LogLines(config.name, config.seed, log_every, log_stream or sys.stdout,
                                config.budget.episodes))
    if resumed is not None:
        for writer in writers:
            writer.resume(resumed.rows)
    continued_from = [*resumed.continued_from, len(resumed.rows)] if resumed is not None else []
    config_yaml = config.to_yaml()

    def save_checkpoint(recorder: EpisodeRecorder, state: dict[str, Any]) -> None:
        for writer in writers:  # the outputs hold every episode up to the checkpoint before it exists
            writer.flush()
        write_checkpoint(run_dir / CHECKPOINT, Checkpoint(
            config_yaml, list(recorder.rows), recorder.last_greedy, recorder.wall_seconds,
            {**state, "rng": capture_rng()}, continued_from, recorder.checkpointed_timesteps))

    recorders: list[EpisodeRecorder] = []
    checkpoints = config.checkpoint_every is not None or config.checkpoint_every_timesteps is not None

    def record(learner: Learner) -> EpisodeRecorder:
        recorder = EpisodeRecorder(config, evaluator, learner, writers, on_episode=on_episode,
                                   save_checkpoint=save_checkpoint if checkpoints else None, start_from=start)
        if resumed is not None:
            recorder.resume(resumed.rows, resumed.last_greedy, resumed.wall_seconds, resumed.learner,
                            resumed.timesteps)
        recorders.append(recorder)
        return recorder

    with stop_on_sigint():
        try:
            params = RUNNERS[config.algo](config, env, evaluator, record, run_dir)
        except CheckpointMismatchError as exc:  # data that checksums but does not fit: not this run's
            raise ConfigError(str(run_dir / CHECKPOINT), "", f"does not fit this run ({exc}); {FIX}.") from None
        finally:
            env.close()
            if bar is not None:
                bar.close()
        interrupted = stop_requested()
        (recorder,) = recorders
        summary = {**recorder.summary(env_optimum(env.unwrapped), params), "interrupted": interrupted,
                   "continued_from": continued_from, "started_from": str(start_from) if start_from else None}
        if config.evaluation is not None and not interrupted:  # the final policy on held-out maps
            summary["evaluation"] = evaluate_run(run_dir, config.evaluation)
        recorder.close(summary)
    if not interrupted:  # a run that ended needs no checkpoint; a stopped one keeps it, to be continued
        (run_dir / CHECKPOINT).unlink(missing_ok=True)
    result = RunResult(run_dir, summary, recorder.frame())
    if interrupted:
        raise TrainingInterrupted(result)
    return result
