"""``harness tune``: an Optuna TPE search over a sweep spec's ``params`` ranges.

Each trial samples one value per key (a float from ``{low, high, log}``, or one of a list's values), trains the
resulting config on seeds first_seed .. first_seed+seeds-1, and scores it by the median over seeds of
`trial_score`: lower is better. The score's unit follows the budget. Under an episode budget it is the
convergence episode; under a budget of environment steps alone (``budget.episodes: null``, how learners with
different episode lengths and vectorized environments compare fairly) the environment step at which the run
converged (its ``convergence_timesteps``). A run that never converged scores between one and two budgets, the
less the more often its greedy policy reached the goal.

The first seed's greedy success curve is reported as 1 - the success rate of the last ``convergence.window``
greedy rollouts: every `REPORT_EVERY` episodes under an episode budget, or at every multiple of
`REPORT_EVERY_STEPS` environment steps under a step budget, so that Optuna's median pruner stops trials that learn
worse than the median trial so far at the same point. The pruner waits `REPORT_EVERY` episodes, or the first fifth
of a step budget, before it prunes anything.

The ``--trials`` still to run are split over the workers, each with a sampler seed of its own (drawn from the
study's trial count and the worker's number, so a resumed search samples new points too). A trial stopped from
outside (an interrupt, its worker killed) is failed, marked `STOPPED_ATTR`, and not counted.

``--trials`` bounds the study's total, however many ``harness tune`` processes (or hosts) share it, and a trial is
counted when it is claimed (`run_share`): a worker asks for no trial once the study holds ``--trials`` (`held`:
finished and counted, or running, or waiting), and a trial it was handed whose number is beyond the bound (two
workers asked at once) is failed unrun, marked `STOPPED_ATTR`. A search whose own workers are done waits for the
trials that other processes run on the study within the bound (`wait_for_others`), so that every process ends
with the same results.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing.connection
import signal
import sys
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pandas as pd
from optuna.storages import BaseStorage
from optuna.trial import TrialState

from harness.config.errors import ConfigError
from harness.config.schema import BudgetConfig, ExperimentConfig
from harness.sweep.launch import EXIT_STORAGE
from harness.sweep.out_folder import check_out_folder, write_file
from harness.sweep.retrying import RetryingStorage, unavailable_in
from harness.sweep.spec import Range, Sweep, cell_config, check_seeds, load_sweep
from harness.sweep.storage import StorageUnavailableError, Timing, name_metric, open_storage, repair_and_warn
from harness.sweep.study import fail_trial
from harness.sweep.tune_trials import (
    POLL_SECONDS,
    STOPPED_ATTR,
    WORKER_ATTR,
    OverBoundError,
    counts,
    fail_dead_trials,
    held,
    run_share,
    sampler_seed,
    shares,
    wait_for_others,
    worker_name,
)
from harness.sweep.urls import mask_url
from harness.sweep.workers import (
    Interrupted,
    SweepRun,
    Worker,
    Workers,
    describe_exit,
    stop_signals,
    stop_signum,
    worker_process,
)

#: Episodes between two reports of the pruning curve under an episode budget.
REPORT_EVERY = 10
#: Environment steps between two reports of the pruning curve under a budget of steps alone.
REPORT_EVERY_STEPS = 500


def _base(sweep: Sweep) -> dict[str, Any]:
    if sweep.base is None:
        raise ConfigError(str(sweep.source), "base", "tuning needs 'base', the experiment config to tune.")
    return sweep.base


def check_search_space(sweep: Sweep) -> None:
    """Build the base config with each key at each end of its range (each of its categories) alone, so that a
    range outside a key's bounds is one `ConfigError` naming ``params.<key>`` before the search, not a failed
    trial each time the sampler lands there."""
    base = _base(sweep)
    for key, space in sweep.spec.params.items():
        for value in (space.low, space.high) if isinstance(space, Range) else space:
            cell_config(base, {key: value}, f"{sweep.spec.name}-check", str(sweep.source))


def _suggest(trial: optuna.Trial, key: str, space: list[Any] | Range) -> Any:
    if isinstance(space, Range):
        return trial.suggest_float(key, space.low, space.high, log=space.log)
    return trial.suggest_categorical(key, space)


def in_steps(budget: BudgetConfig) -> bool:
    """Whether a trial's budget counts environment steps alone, so that its score and pruning curve are in
    environment steps rather than episodes."""
    return budget.episodes is None


def trial_score(summary: dict[str, Any], episodes: pd.DataFrame, config: ExperimentConfig) -> float:
    """One run's score (lower is better), in the budget's unit B (episodes, or environment steps under a budget of
    steps alone): the convergence episode (``convergence_timesteps`` under a step budget) when the run converged,
    else B * (2 - its greedy success share). That share is the fraction of training episodes (of environment
    steps, each episode weighted by its ``steps``, under a step budget) after which the greedy policy reached
    the goal: a run that never converged scores between B and 2 B, worse than any run that did, and better the
    more often its greedy policy got there (so that a search among learners that rarely converge still has a
    direction)."""
    steps = in_steps(config.budget)
    converged = summary["convergence_timesteps" if steps else "convergence_episode"]
    if converged is not None:
        return float(converged)
    budget = float(config.budget.timesteps if steps else config.budget.episodes)  # the validator sets that one
    if not len(episodes):
        return 2.0 * budget
    weights = episodes["steps"].to_numpy(dtype=float) if steps else None  # every episode has a step or more
    share = float(np.average(episodes["greedy_success"].to_numpy(dtype=float), weights=weights))
    return budget * (2.0 - share)


def pruning_hook(trial: optuna.Trial, window: int, *, steps: bool = False) -> Callable[[dict[str, Any]], None]:
    """Report 1 - (greedy success rate of the last ``window`` episodes) every `REPORT_EVERY` episodes, or (with
    ``steps``) at each multiple of `REPORT_EVERY_STEPS` environment steps the run has passed, as that multiple;
    raise `optuna.TrialPruned` when the pruner says so."""
    recent: deque[bool] = deque(maxlen=window)
    reported = [0]  # the last multiple of REPORT_EVERY_STEPS reported

    def point(row: dict[str, Any]) -> int | None:
        if not steps:
            return int(row["episode"]) if row["episode"] % REPORT_EVERY == 0 else None
        mark = int(row["timesteps"]) // REPORT_EVERY_STEPS * REPORT_EVERY_STEPS
        return mark if mark > reported[0] else None

    def hook(row: dict[str, Any]) -> None:
        recent.append(bool(row["greedy_success"]))
        step = point(row)
        if step is not None:
            reported[0] = step
            trial.report(1.0 - sum(recent) / len(recent), step=step)
            if trial.should_prune():
                raise optuna.TrialPruned()

    return hook


#: The file that marks a tuning folder and names its spec (`harness.sweep.out_folder.check_out_folder`).
TUNE_MARKER = "tune.json"




def make_objective(run: SweepRun, sweep: Sweep) -> Callable[[optuna.Trial], float]:
    """The objective of one trial: sample, train every seed, return the median score."""
    from harness.run.train import train

    base = _base(sweep)

    def objective(trial: optuna.Trial) -> float:
        trial.set_user_attr(WORKER_ATTR, worker_name())
        values = {key: _suggest(trial, key, space) for key, space in sweep.spec.params.items()}
        config: ExperimentConfig = cell_config(base, values, f"{sweep.spec.name}-trial{trial.number}",
                                                str(sweep.source))
        scores = []
        steps = in_steps(config.budget)
        try:
            for seed in run.seed_range():
                hook = pruning_hook(trial, config.convergence.window, steps=steps) if seed == run.first_seed else None
                out = Path(run.sweep_dir) / f"trial-{trial.number}" / f"seed-{seed}"
                result = train(config, seed=seed, out=out, progress=False, on_episode=hook)
                scores.append(trial_score(result.summary, result.episodes, config))
        except KeyboardInterrupt:  # Interrupted (SIGINT, SIGTERM) included; Optuna fails the trial
            signum = stop_signum()  # what stopped the search, when its parent stopped this worker
            trial.set_user_attr(STOPPED_ATTR, f"stopped by {signal.Signals(signum).name if signum else 'SIGINT'}")
            raise
        for seed, score in zip(run.seed_range(), scores, strict=True):  # scalars: one attribute per seed
            trial.set_user_attr(f"score.seed-{seed}", score)
        return float(np.median(scores))

    return objective


#: The objective's name in the study (optuna-dashboard shows it): the median over seeds of `trial_score`, under
#: an episode budget and under a budget of environment steps alone.
METRIC_NAME = "median_convergence_episode"
METRIC_NAME_STEPS = "median_convergence_timesteps"


def open_search_storage(run: SweepRun, *, wait_for_server: bool = False) -> BaseStorage:
    """The search's storage: its journal, or its RDB server with every call retried while the server is away
    (`RetryingStorage`), since Optuna's ``optimize`` makes the calls. ``wait_for_server``: a worker, whose
    parent reached the server a moment ago, also retries opening it."""
    storage = open_storage(run.storage_url, Path(run.sweep_dir), wait_for_server=wait_for_server)
    return storage if run.storage_url is None else RetryingStorage(storage, run.storage_url)


def _open(run: SweepRun, sweep: Sweep, seed: int | None = None, storage: BaseStorage | None = None) -> optuna.Study:
    """Create or load the study (on ``storage``, else the run's, opened here); ``seed`` seeds this process's
    sampler (every worker gets its own)."""
    budget = BudgetConfig.model_validate(_base(sweep)["budget"])
    steps = in_steps(budget)
    warmup = int(budget.timesteps or 0) // 5 if steps else REPORT_EVERY
    storage = storage if storage is not None else open_search_storage(run, wait_for_server=True)
    study = optuna.create_study(study_name=f"{sweep.spec.name}-tune", storage=storage, direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=seed),
                                pruner=optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=warmup),
                                load_if_exists=True)
    if study.metric_names is None:
        name_metric(study, METRIC_NAME_STEPS if steps else METRIC_NAME)
    return study














class _NoInterruptTraceback(logging.Filter):
    """Keep Optuna's line on a trial an interrupt failed, without its traceback (the parent says what stopped)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and isinstance(record.exc_info[1], OverBoundError):
            return False  # not a trial that ran: nothing to say
        if record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt):
            record.exc_info = None
        return True


def _work(run: SweepRun, sweep: Sweep, share: int, seed: int, report: multiprocessing.connection.Connection) -> None:
    """A worker: run up to ``share`` trials, fewer once the study holds ``run.trials`` (`run_share`). A storage
    that stayed away past the retry bound ends it with `EXIT_STORAGE`, the error sent to the parent, which prints
    it."""
    with worker_process():
        logging.getLogger("optuna.study._optimize").addFilter(_NoInterruptTraceback())
        try:
            study = _open(run, sweep, seed)
            run_share(study, make_objective(run, sweep), share, run.trials)
        except Exception as exc:
            outage = unavailable_in(exc)
            if outage is None:
                raise
            report.send((outage.where, outage.problem))
            sys.exit(EXIT_STORAGE)










@dataclass
class _Searcher:
    """The parent's view of its workers: each one's process and share of the trials."""

    run: SweepRun
    sweep: Sweep
    study: optuna.Study
    storage: BaseStorage  # the study's, for failing the trials a dead worker left running
    workers: Workers = field(default_factory=Workers)
    started: int = 0

    def start(self, share: int) -> None:
        seed = sampler_seed(len(self.study.trials), self.started)
        self.started += 1
        receive, send = self.workers.context.Pipe(duplex=False)
        self.workers.start(_work, self.run, self.sweep, share, seed, send, share=share, report=receive)
        send.close()

    def done_by(self, pid: int) -> int:
        """How many trials that count (`counts`) worker ``pid`` ran."""
        name = worker_name(pid)
        return sum(1 for t in self.study.get_trials(deepcopy=False)
                   if t.user_attrs.get(WORKER_ATTR) == name and counts(t))

    def fail_running(self, pid: int, reason: str) -> None:
        """Fail the trials that worker ``pid`` left running (killed before Optuna could fail them)."""
        name = worker_name(pid)
        for trial in self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            if trial.user_attrs.get(WORKER_ATTR) == name:
                fail_trial(self.storage, trial, {STOPPED_ATTR: reason})

    def wait(self) -> None:
        """Until every worker has ended: a worker that died has its running trial failed and (once per worker)
        a replacement for the rest of its share."""
        restarts = len(self.workers.running)
        grace = Timing.from_env().grace_seconds
        while self.workers.running:
            self.workers.kill_frozen(grace, "tuning worker")  # its exit comes through wait()
            for worker in self.workers.wait(POLL_SECONDS):
                proc = worker.process
                if proc.exitcode == 0:
                    continue
                if proc.exitcode == EXIT_STORAGE:
                    raise self.outage(worker)
                how = describe_exit(proc.exitcode)
                self.fail_running(proc.pid, f"its worker (pid {proc.pid}) {how}")
                left = worker.share - self.done_by(proc.pid)
                if restarts > 0 and left > 0:
                    restarts -= 1
                    print(f"warning: tuning worker {proc.pid} {how}; starting a new worker for its {left} "
                          "trials left", file=sys.stderr)
                    self.start(left)
                else:
                    print(f"warning: tuning worker {proc.pid} {how}; no restarts left", file=sys.stderr)

    def outage(self, worker: Worker) -> StorageUnavailableError:
        """The error of a worker that ended because the storage stayed away (`EXIT_STORAGE`); from now on this
        process does not wait on the storage either: the trials left running are failed on resume."""
        where, problem = "--storage: " + mask_url(self.run.storage_url), "the study storage did not answer"
        with contextlib.suppress(EOFError, OSError):
            if worker.report is not None and worker.report.poll():
                where, problem = worker.report.recv()
        error = StorageUnavailableError(where, problem)
        if isinstance(self.storage, RetryingStorage):
            self.storage.gave_up = error
        return error

    def stop(self, reason: str) -> None:
        """Stop every worker (`Workers.stop`); fail what they left running."""
        for pid in self.workers.stop():
            with contextlib.suppress(Exception):
                self.fail_running(pid, reason)


class TuneInterrupted(Interrupted):
    """SIGINT or SIGTERM reached ``harness tune``; ``study`` and ``tune_dir`` say where it stopped."""

    def __init__(self, signum: int, study: optuna.Study, tune_dir: Path) -> None:
        super().__init__(signum)
        self.study = study
        self.tune_dir = tune_dir


class TuneStorageError(StorageUnavailableError):
    """The study's storage stayed away past the retry bound during a search in ``tune_dir``."""

    def __init__(self, where: str, problem: str, tune_dir: Path) -> None:
        super().__init__(where, problem)
        self.tune_dir = tune_dir


def tune(spec_path: str | Path, *, trials: int, seeds: int | None = None, workers: int = 1,
         storage: str | None = None, overrides: dict[str, Any] | None = None,
         out: str | Path | None = None) -> tuple[Path, optuna.Study]:
    """Run (or continue) the search until the study counts ``trials`` trials (`counted`), split over the
    workers; write ``tune.csv`` (every trial) and ``best.yaml`` (the best trial's config) into the tuning folder.

    Raises:
        ConfigError: a bad spec or option, before any trial.
        TuneInterrupted: SIGINT or SIGTERM; the workers are stopped and their running trials failed.
        TuneStorageError: the RDB server stayed away past the retry bound (a shorter restart is retried and
            costs nothing); the workers are stopped, and a resume fails the trials they left running.
    """
    if trials < 1 or workers < 1:
        raise ConfigError("--trials" if trials < 1 else "--workers", "", "must be at least 1.")
    check_seeds(seeds, 1)
    sweep = load_sweep(spec_path, overrides)
    if not sweep.spec.params:
        raise ConfigError(str(spec_path), "params", "tuning needs at least one key to search.")
    check_search_space(sweep)
    tune_dir = Path(out) if out is not None else Path("runs") / f"{sweep.spec.name}-tune"
    check_out_folder(tune_dir, TUNE_MARKER, sweep.spec.name, legacy=("study.journal", "tune.csv"))
    tune_dir.mkdir(parents=True, exist_ok=True)
    write_file(tune_dir / TUNE_MARKER, json.dumps({"name": sweep.spec.name,
                                                   "spec": str(sweep.source.resolve())}, indent=2) + "\n")
    per_trial = sweep.spec.seeds if seeds is None else seeds
    run = SweepRun(str(spec_path), dict(overrides or {}), str(tune_dir), storage, per_trial, trials=trials,
                   first_seed=sweep.spec.first_seed)
    if run.storage_url is None:
        repair_and_warn(tune_dir)  # a torn tail, as for a sweep
    storage = open_search_storage(run)
    study = _open(run, sweep, storage=storage)  # create the study once, before the workers race to
    fail_dead_trials(study, storage)
    searcher = _Searcher(run, sweep, study, storage)  # the workers are handed the sweep loaded here
    with stop_signals():
        try:
            for share in shares(max(0, trials - held(study)), workers):
                searcher.start(share)
            searcher.wait()
            wait_for_others(study, storage)
        except Interrupted as exc:
            searcher.stop(f"stopped by {signal.Signals(exc.signum).name}")
            raise TuneInterrupted(exc.signum, study, tune_dir) from None
        except StorageUnavailableError as exc:
            searcher.stop("stopped: the study storage did not answer")
            raise TuneStorageError(exc.where, exc.problem, tune_dir) from None
        except BaseException:
            searcher.stop("stopped: harness tune ended")
            raise
    _write_results(study, sweep, tune_dir)
    return tune_dir, study


def _write_results(study: optuna.Study, sweep: Sweep, tune_dir: Path) -> None:
    """``tune.csv`` (every trial), and the best trial's ``best.yaml`` (its config) and ``best.json``."""
    study.trials_dataframe().to_csv(tune_dir / "tune.csv", index=False)
    if not any(t.state == TrialState.COMPLETE for t in study.trials):
        return
    best = study.best_trial
    config = cell_config(_base(sweep), best.params, f"{sweep.spec.name}-best", str(sweep.source))
    (tune_dir / "best.yaml").write_text(config.to_yaml(), encoding="utf-8")
    (tune_dir / "best.json").write_text(json.dumps({"trial": best.number, "value": best.value,
                                                    "params": best.params}, indent=2) + "\n", encoding="utf-8")


def describe(study: optuna.Study) -> str:
    """One line per finished trial state, and the best trial."""
    states: dict[str, int] = {}
    for trial in study.trials:
        states[trial.state.name] = states.get(trial.state.name, 0) + 1
    line = ", ".join(f"{n} {s.lower()}" for s, n in sorted(states.items()))
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        return f"trials: {line}; none complete"
    best = study.best_trial
    return f"trials: {line}; best #{best.number}: {best.value} with {json.dumps(best.params)}"
